"""Damage coupled to the element partition method: cells reaching D_c are cut with the tensile or the
Mohr–Coulomb normal, and from then on their faces carry contact (and friction)."""

import numpy as np
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.damage import Damage, DamageParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.stepping import LoadStepper, StepperOptions

P = DamageParameters()


def run_box(comm, strain, contact=None, **kw):
    """Unit cube on rollers strained along z to `strain` in 8 steps, damage + EPM growing from nothing."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = Damage(DamageParameters(**kw))
    epm = ElementPartition(domain, contact or ContactParameters(), grow=True)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    scene = Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, strain)], epm=epm)
    report = LoadStepper(scene.solver, scene.set_load, scene.hooks,
                         StepperOptions(initial_step=1 / 8, max_step=1 / 8, min_step=1 / 512)).run()
    assert report.completed, report.failure
    n_cells = domain.topology.index_map(3).size_global
    normals = np.concatenate(comm.allgather(epm.cells.partition.normal))
    return scene, epm, n_cells, normals


def test_tensile_failure_cuts_every_cell_normal_to_the_load(comm):
    """Uniaxial tension to 3× the onset strain σ_t/E: D = 1 − λσ_t/(Eε) = 0.967 ≥ D_c everywhere, so
    every cell is cut with its normal along the load (|n_z| = 1 to 1e-10: a principal direction of a
    uniaxial state) and the open cracks transmit nothing: the reaction falls below 1e-4 of σ_t."""
    scene, epm, n_cells, normals = run_box(comm, 3 * P.sigma_t / P.E)
    assert epm.cells.count() == n_cells
    np.testing.assert_allclose(np.abs(normals[:, 2]), 1.0, atol=1e-10)
    assert abs(scene.reactions()[0]) <= 1e-4 * P.sigma_t


def test_shear_failure_cuts_on_the_mohr_coulomb_plane_and_friction_carries_load(comm):
    """Uniaxial compression to 2.5× the onset strain σ_c/E (tension cut-off by stress, so the cells fail
    in shear): every cell is cut by a plane at α = 45° − φ/2 = 30° to the load axis, i.e. |n_z| = sin 30°
    (1e-10; the lateral direction is degenerate, only the angle to the load is defined). The closed,
    sliding faces transmit compression through the normal penalty: with friction μ = 2 > tan 60° the
    planes stick and the block carries at least 10× the load it carries when they slide (a weak shear
    penalty K_s = 1e-3 K_n, not 0, keeps the all-cut block from becoming a mechanism)."""
    strain = -2.5 * P.sigma_c / P.E
    scene, epm, n_cells, normals = run_box(comm, strain, ContactParameters(K_s=1e6), tension_onset="stress")
    assert epm.cells.count() == n_cells
    np.testing.assert_allclose(np.abs(normals[:, 2]), np.sin(np.radians(30.0)), atol=1e-10)
    frictionless = -scene.reactions()[0]
    sticking, _, _, _ = run_box(comm, strain, ContactParameters(friction=2.0), tension_onset="stress")
    assert -sticking.reactions()[0] >= 10 * frictionless > 0


def test_damage_epm_serial_equals_parallel(comm):
    """Tension with heterogeneous strength (Weibull, seeded by original cell index) on COMM_WORLD and
    COMM_SELF: the same cut cells and reaction history (1e-9 relative)."""
    from rockfrac_fx import compat
    from rockfrac_fx.heterogeneity import weibull_field

    results = []
    for c in (comm, MPI.COMM_SELF):
        domain = box_mesh(c, (1.0, 1.0, 2.0), (3, 3, 5))
        law = Damage(DamageParameters(sigma_t=weibull_field(domain, P.sigma_t, 4.0, seed=3)))
        epm = ElementPartition(domain, ContactParameters(), grow=True)
        fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
        driven = [Displacement(Face("zmax"), 2, 2 * 2.5 * P.sigma_t / P.E)]
        scene = Scene(domain, law, fixed, driven, epm=epm)
        curve = []
        LoadStepper(scene.solver, scene.set_load, scene.hooks,
                    StepperOptions(initial_step=1 / 10, max_step=1 / 10, min_step=1 / 640),
                    on_step=lambda rec, s=scene, out=curve: out.append(s.reactions()[0])).run()
        keys = compat.original_cell_index(domain)[epm.cells.partition.cells]
        results.append((np.sort(np.concatenate(c.allgather(keys))), np.array(curve)))
    (kw, cw), (ks, cs) = results
    assert len(ks) > 0
    np.testing.assert_array_equal(kw, ks)
    np.testing.assert_allclose(cw, cs, rtol=0, atol=1e-9 * np.abs(cs).max())
