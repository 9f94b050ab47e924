"""Damage coupled to the element partition method: cells reaching D_c are cut with the tensile or the
Mohr–Coulomb normal, and from then on their faces carry contact (and friction)."""

import numpy as np
import pytest
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.epm.contact import ContactParameters, contact_tractions
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.damage import Damage, DamageParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.stepping import LoadStepper, StepperOptions

P = DamageParameters()


def run_box(comm, strain, contact=None, plane_strain=False, **kw):
    """Unit cube on rollers strained along z to `strain` in 8 steps, damage + EPM growing from nothing.
    plane_strain: y held on both faces, so the principal directions are distinct (x most tensile).
    One hexahedron (5 tets): every cell sees the same homogeneous state, so nothing localises."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (2, 2, 2))
    law = Damage(DamageParameters(**kw))
    epm = ElementPartition(domain, contact or ContactParameters(), grow=True)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    if plane_strain:
        fixed.append(Fixed(Face("ymax"), (1,)))
    scene = Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, strain)], epm=epm)
    report = LoadStepper(scene,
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


def test_shear_failure_cuts_on_the_mohr_coulomb_plane_and_faces_carry_contact(comm):
    """Plane-strain compression (y held, x free) to 2.5× the onset strain σ_c/E (tension cut-off by
    stress, so the cells fail in shear; Mohr–Coulomb ignores the intermediate σ_yy, so the onset is still
    σ_zz = σ_c): every cell is cut by a plane through y at α = 45° − φ/2 = 30° to the load axis, i.e.
    |n_z| = sin 30°, |n_x| = cos 30°, n_y = 0 (1e-10). (Under uniaxial compression the lateral
    directions would be degenerate and the planes' azimuths round-off.) From then on the faces carry
    contact: the crack faces transmit a compressive normal force Σ A_c t_n > 0 and the block still
    carries compression (a weak shear penalty K_s = 1e-2 K_n keeps the all-cut block from becoming a
    mechanism)."""
    strain = -2.5 * P.sigma_c / P.E
    scene, epm, n_cells, normals = run_box(comm, strain, ContactParameters(K_s=1e7), plane_strain=True,
                                           tension_onset="stress")
    assert epm.cells.count() == n_cells
    np.testing.assert_allclose(np.abs(normals), np.tile([np.cos(np.pi / 6), 0.0, 0.5], (n_cells, 1)),
                               atol=1e-10)
    t_n, _ = contact_tractions(scene.u, epm.cells, epm.K_n, epm.K_s, epm.h)
    transmitted = compat.assemble_scalar(compat.form(epm.cells.weight * t_n * scene.dx), comm)
    assert transmitted > 0
    assert scene.reactions()[0] < 0


@pytest.mark.parallel
def test_damage_epm_serial_equals_parallel(comm):
    """Tension with heterogeneous strength (Weibull, seeded by original cell index) on COMM_WORLD and
    COMM_SELF: the same cut cells and reaction history (1e-7 of the peak: two solves stopped at Newton's
    rtol 1e-9 differ by that times the conditioning; a different cut or damage step moves it by ≥ 1e-4)."""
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
        LoadStepper(scene,
                    StepperOptions(initial_step=1 / 10, max_step=1 / 10, min_step=1 / 640),
                    on_step=lambda rec, s=scene, out=curve: out.append(s.reactions()[0])).run()
        keys = compat.original_cell_index(domain)[epm.cells.partition.cells]
        results.append((np.sort(np.concatenate(c.allgather(keys))), np.array(curve)))
    (kw, cw), (ks, cs) = results
    assert len(ks) > 0
    np.testing.assert_array_equal(kw, ks)
    np.testing.assert_allclose(cw, cs, rtol=0, atol=1e-7 * np.abs(cs).max())


def test_damage_changes_in_cut_cells_do_not_count_as_post_step_changes(comm):
    """A cut cell's bulk stress is the contact's residual, so its D no longer matters: the scene hands the
    EPM's cut mask to the damage law, whose post-step change count then skips cut cells. Checked on a
    box pulled far past the tensile onset (every cell's D rises): all cells cut → 0 changes; none → all."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = Damage(P)
    epm = ElementPartition(domain, ContactParameters(), grow=True)
    scene = Scene(domain, law, [Fixed(Face("zmin"), (0, 1, 2))],
                  [Displacement(Face("zmax"), 2, 5 * P.sigma_t / P.E)], epm=epm)
    assert law.history.cut_mask is not None
    scene.set_load(1.0)
    assert scene.solver.solve().converged
    n_cells = domain.topology.index_map(3).size_global
    for cut, expected in ((True, 0), (False, n_cells)):
        law.D.x.array[:] = 0.0
        law.history.cut_mask = lambda c=cut: np.full(len(law.D.x.array), c)
        law.history.commit()
        assert law.history.post_step() == expected
