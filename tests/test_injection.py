"""rockfrac_fx.injection: volume control of a pressurised crack against pressure control.

Scene: the quarter model of cases/sneddon_penny.py on a coarse mesh (elastic rock, a pressurised disc
flaw, no growth), in one load step. Pressure control with pressure P gives the opening volume V; volume
control with V must find P and the same displacement: one equilibrium, two controls. The face x = 0
may be slid along z, across the crack plane: a prescribed displacement on nodes of pressurised cut
cells that opens them, which puts the Dirichlet part of the volume bᵀu into the constraint.
"""

import numpy as np
import pytest

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.flaws import disc
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.elastic import Elastic
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import ParameterError

A, CELLS, PRESSURE = 1.0, 4, 1.0e6
L = 4 * A


def penny_scene(comm, shift: float, injected_volume: float | None = None, pressure: float | None = PRESSURE):
    domain = box_mesh(comm, (L, L, 2 * L), (CELLS + 1, CELLS + 1, 2 * CELLS + 2), origin=(0.0, 0.0, -L))
    epm = ElementPartition(domain, ContactParameters(),
                           flaws=[disc((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), A, pressurised=True, name="penny")],
                           pressure=pressure, grow=False)
    fixed = [Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,)), Fixed(Face("zmin"), (2,)),
             Fixed(Face("zmax"), (2,))]
    return Scene(domain, Elastic(30.5e9, 0.2), fixed, [Displacement(Face("xmin"), 2, shift)], epm=epm,
                 name="injection_test", injected_volume=injected_volume)


def solve_once(scene: Scene) -> tuple[float, np.ndarray]:
    """(opening volume, displacement per input node: rank- and partition-independent) after one step to
    the full load."""
    scene.set_load(1.0)
    result = scene.solver.solve()
    assert result.converged, result.reason_name
    volume = compat.assemble_scalar(scene.epm.opening_volume(scene.u, scene.dx), scene.domain.comm)
    n = scene.space.dofmap.index_map.size_local
    keys = compat.dof_input_node_index(scene.space)[:n]
    parts = scene.domain.comm.allgather((keys, scene.u.x.array.reshape(-1, 3)[:n]))
    u = np.concatenate([p[1] for p in parts])[np.argsort(np.concatenate([p[0] for p in parts]))]
    return volume, u


@pytest.mark.parametrize("shift", [0.0, -2e-5])
def test_volume_control_finds_the_pressure_of_pressure_control(comm, shift):
    """The volume-controlled solve of the volume V that pressure P produced finds P (1e-9: Newton's
    rtol on a linear problem solved by LU) and the same displacement, with x = 0 held or slid by 20 µm
    (of the order of Sneddon's opening: the Dirichlet part of the volume matters)."""
    by_pressure = penny_scene(comm, shift)
    volume, u_pressure = solve_once(by_pressure)
    assert volume > 0
    by_volume = penny_scene(comm, shift, injected_volume=volume, pressure=0.0)
    injected, u_volume = solve_once(by_volume)
    assert injected == pytest.approx(volume, rel=1e-12)
    assert float(by_volume.epm.pressure.value) == pytest.approx(PRESSURE, rel=1e-9)
    np.testing.assert_allclose(u_volume, u_pressure, rtol=0, atol=1e-9 * np.abs(u_pressure).max())
    if shift == 0.0:   # linear, from rest: V = p bᵀK⁻¹b, the compliance the bordered step computes
        assert by_volume.volume_control.compliance == pytest.approx(volume / PRESSURE, rel=1e-9)


def test_mechanism_flag_names_the_first_state_past_the_growth_bound(comm):
    """The first committed state sets the reference compliance; a later one whose compliance exceeds
    mechanism_growth × it is named in `mechanism` (volume, pressure, growth), and only the first."""
    scene = penny_scene(comm, 0.0, injected_volume=1e-6, pressure=0.0)
    control = scene.volume_control
    scene.set_load(1.0)
    assert control.solve().converged
    control.commit()
    assert control.mechanism is None
    reference, bound = control.compliance, control.mechanism_growth
    for growth in (0.5 * bound, 2 * bound, 4 * bound):
        control.compliance = growth * reference
        control.commit()
    assert control.mechanism == {"volume": 1e-6, "pressure": float(scene.epm.pressure.value),
                                 "compliance_growth": pytest.approx(2 * bound, rel=1e-12)}


def test_volume_control_needs_pressurised_cracks(comm):
    """Volume control of a scene whose partition has no fluid pressure, or of no volume, is refused with
    the parameter named."""
    with pytest.raises(ParameterError, match="injected_volume"):
        penny_scene(comm, 0.0, injected_volume=1e-3, pressure=None)
    with pytest.raises(ParameterError, match="injected_volume"):
        penny_scene(comm, 0.0, injected_volume=0.0, pressure=0.0)
