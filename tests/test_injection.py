"""rockfrac_fx.injection: volume control of a pressurised crack against pressure control.

Scene: the quarter model of cases/sneddon_penny.py on a coarse mesh (elastic rock, a pressurised disc
flaw, no growth), in one load step. Pressure control with pressure P gives the opening volume V; volume
control with V must find P and the same displacement: one equilibrium, two controls. The face x = 0
may be slid along z, across the crack plane: a prescribed displacement on nodes of pressurised cut
cells that opens them, which puts the Dirichlet part of the volume bᵀu into the constraint.
"""

import numpy as np
import pytest
from mpi4py import MPI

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
    """(opening volume, owned displacement values) after one step to the full load."""
    scene.set_load(1.0)
    result = scene.solver.solve()
    assert result.converged, result.reason_name
    volume = compat.assemble_scalar(scene.epm.opening_volume(scene.u, scene.dx), scene.domain.comm)
    n = scene.space.dofmap.index_map.size_local * scene.space.dofmap.index_map_bs
    return volume, scene.u.x.array[:n].copy()


@pytest.mark.parametrize("shift", [0.0, -2e-5])
def test_volume_control_finds_the_pressure_of_pressure_control(comm, shift):
    """The volume-controlled solve of the volume V that pressure P produced finds P (1e-9: Newton's
    rtol on a linear problem solved by LU) and the same displacement, with x = 0 held or slid by 20 µm
    (of the order of Sneddon's opening: the Dirichlet part of the volume matters)."""
    by_pressure = penny_scene(comm, shift)
    volume, u_pressure = solve_once(by_pressure)
    assert volume > 0
    by_volume = penny_scene(comm, shift, injected_volume=volume, pressure=0.0)
    assert solve_once(by_volume)[0] == pytest.approx(volume, rel=1e-12)
    assert float(by_volume.epm.pressure.value) == pytest.approx(PRESSURE, rel=1e-9)
    scale = comm.allreduce(float(np.abs(u_pressure).max(initial=0.0)), op=MPI.MAX)
    np.testing.assert_allclose(by_volume.u.x.array[:len(u_pressure)], u_pressure, rtol=0, atol=1e-9 * scale)


def test_volume_control_needs_pressurised_cracks(comm):
    """Volume control of a scene whose partition has no fluid pressure, or of no volume, is refused with
    the parameter named."""
    with pytest.raises(ParameterError, match="injected_volume"):
        penny_scene(comm, 0.0, injected_volume=1e-3, pressure=None)
    with pytest.raises(ParameterError, match="injected_volume"):
        penny_scene(comm, 0.0, injected_volume=0.0, pressure=0.0)
