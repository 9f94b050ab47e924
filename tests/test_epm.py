"""Element partition method: contact transmits compression, opens in tension, friction sticks or
slides, the pressurised penny crack matches Sneddon, and cutting is the same serially and on 2 ranks."""

import json
from pathlib import Path

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.epm.contact import ContactParameters, contact_tractions, gap
from rockfrac_fx.epm.flaws import disc, inclined_normal, rectangle
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed, Point
from rockfrac_fx.materials.elastic import Elastic
from rockfrac_fx.scene import Scene
from rockfrac_fx.stepping import LoadStepper, StepperOptions

E, NU = 30.5e9, 0.2


def through_flaw_scene(comm, sign, contact=None):
    """Unit cube on rollers, pulled (sign +1) or pushed (−1) by 1e-4 along z, cut across its whole
    section by a horizontal flaw at z = 0.5 (mid-layer)."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (4, 4, 6))
    flaw = rectangle((0.5, 0.5, 0.5), (0, 0, 1), (1, 0, 0), 0.6, 0.6, name="through")
    epm = ElementPartition(domain, contact or ContactParameters(), flaws=[flaw], grow=False)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    scene = Scene(domain, Elastic(E, NU), fixed, [Displacement(Face("zmax"), 2, sign * 1e-4)], epm=epm)
    return scene, epm


def solve_steps(scene, steps=2):
    report = LoadStepper(scene,
                         StepperOptions(initial_step=1 / steps, max_step=1 / steps)).run()
    assert report.completed, report.failure
    return report


def test_closed_flaw_transmits_compression(comm):
    """Compression across a closed through-flaw: the contact traction integrated over the crack equals
    the reaction (equilibrium of the upper half); the cut layer's residual bulk stiffness (1e-6) carries
    the rest, so the contact share is ≥ 99 % (it is ~1 − 1e-5)."""
    scene, epm = through_flaw_scene(comm, -1)
    solve_steps(scene)
    (reaction,) = scene.reactions()
    t_n, _ = contact_tractions(scene.u, epm.cells, epm.K_n, epm.K_s, epm.h)
    transmitted = compat.assemble_scalar(compat.form(epm.cells.weight * t_n * scene.dx), comm)
    assert epm.cells.area() == pytest.approx(1.0, rel=1e-12)   # the whole cross-section is cut
    assert reaction < 0
    assert transmitted >= 0.99 * abs(reaction)
    assert transmitted <= 1.0001 * abs(reaction)


def test_open_flaw_transmits_nothing(comm):
    """Tension across the same flaw: it opens (g > 0 everywhere), no contact force, and the reaction
    is only the residual bulk stiffness of the cut layer: below 1e-4 of the intact block's E·d."""
    scene, epm = through_flaw_scene(comm, +1)
    solve_steps(scene)
    (reaction,) = scene.reactions()
    _, g, _ = gap(scene.u, epm.cells)
    opening = compat.assemble_scalar(compat.form(epm.cells.weight * g * scene.dx), comm)
    assert opening == pytest.approx(1e-4, rel=1e-3)    # the whole 1e-4 stretch opens the crack
    assert abs(reaction) <= 1e-4 * E * 1e-4


def inclined_penny(comm, friction, dip=30.0):
    """A penny crack (radius 0.25, normal 30° from the load axis) in a unit cube under uniaxial
    compression 1e-4, bottom on rollers and pinned against rigid motion, sides free."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (13, 13, 13))
    flaw = disc((0.5, 0.5, 0.5), inclined_normal(dip), 0.25, name="penny")
    epm = ElementPartition(domain, ContactParameters(friction=friction), flaws=[flaw], grow=False)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Point((0.0, 0.0, 0.0)), (0, 1)),
             Fixed(Point((1.0, 0.0, 0.0)), (1,))]
    scene = Scene(domain, Elastic(E, NU), fixed, [Displacement(Face("zmax"), 2, -1e-4)], epm=epm)
    solve_steps(scene, steps=4)
    _, _, w_t = gap(scene.u, epm.cells)
    slip_form = compat.form(epm.cells.weight * ufl.sqrt(ufl.dot(w_t, w_t)) * scene.dx)
    slip = compat.assemble_scalar(slip_form, comm)
    return slip / epm.cells.area(), -scene.reactions()[0]


def test_frictionless_inclined_flaw_slides_and_friction_sticks(comm):
    """Frictionless: the faces slide by the order of the closed-form mean slip of an inclined penny
    crack, (2/3)·8(1−ν)aτ/(π(2−ν)G) with τ = σ sinβ cosβ (within a factor 2: the 6-cells-per-radius
    staircase and the finite cube dominate). With μ = 0.9 > tan 30° (τ_eff = σ sinβ(cosβ − μ sinβ) < 0 in
    the dip convention of docs/design.md §6 with β measured from the plane) the faces stick: the slip is only
    the stick penalty's own compliance τ·h/K_n (asserted ≤ 1.5× it), an order of magnitude below the
    frictionless slip."""
    slip_free, force = inclined_penny(comm, None)
    slip_stuck, _ = inclined_penny(comm, 0.9)
    sigma, beta, a = force / 1.0, np.radians(30.0), 0.25
    G = E / (2 * (1 + NU))
    tau = sigma * np.sin(beta) * np.cos(beta)
    mean_slip = (2 / 3) * 8 * (1 - NU) * a * tau / (np.pi * (2 - NU) * G)
    assert 0.5 * mean_slip <= slip_free <= 2.0 * mean_slip
    penalty_slip = tau * 1e-3 / 1e9            # τ h / K_n with Table 1's h = 1 mm, K_n = 1 GPa
    assert slip_stuck <= 1.5 * penalty_slip
    assert slip_free >= 5 * penalty_slip


def test_sneddon_penny_case_within_15_percent(comm, shared_tmp):
    """cases/sneddon_penny.py with 18 cells per 4 radii (the finest CI size): the opening volume is within
    15 % of Sneddon's 16(1−ν²)pa³/(3E) (docs/sneddon.md: the error is the disc edge's staircase and the
    finite block, and falls under refinement)."""
    from cases.sneddon_penny import main

    out = Path(shared_tmp) / "sneddon"
    assert main(["--cells", "18", "--out", str(out)]) == 0
    comm.barrier()
    summary = json.loads((out / "summary.json").read_text())
    for key in ("E", "nu", "p", "a"):
        assert key in summary["parameters"]
    assert summary["sneddon_volume"] == pytest.approx(16 * (1 - 0.2**2) * 1e6 / (3 * 30.5e9), rel=1e-12)
    assert abs(summary["volume_ratio"] - 1) <= 0.15


def notched_vmib_scene(comm):
    """A small VMIB block (E, ν of Table 1) with a sawn edge notch (an EPM flaw) pulled along z: the
    post-step routine cuts the cells whose worst bond is fully softened."""
    from rockfrac_fx.materials.vmib import VMIB, VMIBParameters
    from rockfrac_fx.sphere import get_rule

    domain = box_mesh(comm, (0.1, 0.05, 0.2), (7, 4, 13))
    notch = rectangle((0.015, 0.025, 0.1 + 1e-4), (0, 0, 1), (1, 0, 0), 0.015, 0.03, name="notch")
    epm = ElementPartition(domain, ContactParameters(), flaws=[notch], grow=True)
    law = VMIB(VMIBParameters(), get_rule("lebedev-14"))
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    total = 2.0 * VMIBParameters().eps_t * 0.2
    return Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, total)], epm=epm), epm


def cut_keys(scene, epm):
    """Original indices of the cut cells and their section areas, gathered and sorted on every rank."""
    keys = compat.original_cell_index(scene.domain)[epm.cells.partition.cells]
    parts = scene.domain.comm.allgather((keys, epm.cells.partition.area))
    k = np.concatenate([p[0] for p in parts])
    a = np.concatenate([p[1] for p in parts])
    order = np.argsort(k)
    return k[order], a[order]


@pytest.mark.parallel
def test_growth_is_the_same_serially_and_in_parallel(comm):
    """The notched VMIB block on COMM_WORLD and on COMM_SELF: the same steps, the same cut cells (by original
    cell index) and the same load–displacement curve, up to the first cut to 1e-7 of the peak (two solves
    stopped at Newton's rtol 1e-9 differ by that times the conditioning, seen up to 2e-9 of the peak from
    run to run; a different step or cut moves it by ≥ 1e-3). A new section follows the strain of a fully
    softened cell, whose nodes may hang on bonds of stiffness f_min·E = 1e-6 E: Newton's rtol 1e-9 fixes
    that strain only to ~1e-9/f_min = 1e-3, so per-cell areas are held to 1e-2, the total (≈90 sections,
    at most a few of them turned) to 1e-4 (seen: 2e-10 on one CPU, 6e-6 on another), and the curve from
    the first cut on, which the turned sections' contact carries, to 1e-4 of the peak (seen: 2.4e-6).
    Cells must actually be cut."""
    results = []
    for c in (comm, MPI.COMM_SELF):
        scene, epm = notched_vmib_scene(c)
        initial = epm.cells.count()
        curve = []
        report = LoadStepper(scene,
                             StepperOptions(initial_step=0.05, max_step=0.05, min_step=0.05 / 32),
                             on_step=lambda rec, s=scene, out=curve: out.append(s.reactions()[0])).run()
        results.append((report, np.array(curve), *cut_keys(scene, epm), initial))
    (rw, cw, kw, aw, iw), (rs, cs, ks, as_, is_) = results
    assert [r.fraction for r in rw.records] == [r.fraction for r in rs.records]
    assert len(ks) > is_ > 0, "the post-step routine cut no cell"
    np.testing.assert_array_equal(kw, ks)
    first_cut = next(i for i, r in enumerate(rs.records) if r.changes > 0)
    peak = np.abs(cs).max()
    np.testing.assert_allclose(cw[:first_cut], cs[:first_cut], rtol=0, atol=1e-7 * peak)
    np.testing.assert_allclose(cw[first_cut:], cs[first_cut:], rtol=0, atol=1e-4 * peak)
    np.testing.assert_allclose(aw, as_, rtol=1e-2)
    assert aw.sum() == pytest.approx(as_.sum(), rel=1e-4)


def test_new_cuts_touching_a_pressurised_crack_are_pressurised(comm):
    """Fluid follows the crack it joins: a candidate cell sharing a vertex with a pressurised cut cell is
    pressurised, any other is not. Checked against an independent vertex-sharing count on the global
    numpy mesh, on any number of ranks (the wet cell may be a ghost)."""
    from meshes.box import box_points_cells
    from rockfrac_fx.epm.contact import CutCells
    from rockfrac_fx.epm.marking import cut_through_centroids, touches_pressurised

    nodes = (4, 4, 4)
    domain = box_mesh(comm, (1.0, 1.0, 1.0), nodes)
    _, global_cells = box_points_cells((1.0, 1.0, 1.0), nodes)
    wet_key = 67
    expected = np.isin(global_cells, global_cells[wet_key]).any(axis=1)
    cells = CutCells(domain)
    keys = compat.original_cell_index(domain)
    owned = np.flatnonzero(keys[: cells.n_owned] == wet_key)
    part = cut_through_centroids(cells, owned, np.tile([0.0, 0.0, 1.0], (len(owned), 1)), 1.0)
    assert cells.add(part, pressurised=True) == 1
    candidates = np.arange(cells.n_owned, dtype=np.int32)
    wet = touches_pressurised(domain, cells, candidates)
    np.testing.assert_array_equal(wet, expected[keys[candidates]])


def test_keep_vertices_held_refuses_a_cut_that_frees_a_vertex(comm):
    """Of the cells around an interior vertex all but one are cut; the post-step filter refuses to cut the
    last one (the vertex would be held by cut cells only: a band, not a crack surface) and accepts a
    candidate in the far corner, whose vertices all keep uncut cells; the same on any number of ranks."""
    from rockfrac_fx.epm.marking import cut_through_centroids, keep_vertices_held

    domain = box_mesh(comm, (1.0, 1.0, 1.0), (4, 4, 4))
    epm = ElementPartition(domain, ContactParameters(), flaws=[], grow=True)
    cells = epm.cells
    n = cells.n_owned
    vertices = cells.vertices[:n]
    keys = compat.original_cell_index(domain)[:n]
    around = np.flatnonzero(np.isclose(vertices, 1 / 3).all(axis=2).any(axis=1))
    far = np.flatnonzero((vertices > 0.6).all(axis=(1, 2)))[:1]
    last_key = max(sum(comm.allgather(keys[around].tolist()), []))
    assert sum(comm.allgather(len(around))) >= 4
    first = around[keys[around] != last_key]
    normals = np.tile([0.0, 0.0, 1.0], (len(first), 1))
    cells.add(cut_through_centroids(cells, first, normals, epm.length_scale))
    candidates = np.concatenate([around[keys[around] == last_key], far]).astype(np.int32)
    kept = keep_vertices_held(cells, candidates)
    is_last = keys[candidates] == last_key
    assert not kept[is_last].any()
    assert kept[~is_last].all()
    assert sum(comm.allgather(int(is_last.sum()))) == 1 and sum(comm.allgather(int((~is_last).sum()))) >= 1
