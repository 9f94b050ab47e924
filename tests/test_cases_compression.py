"""The paper's compression examples (cases/two_inclined_cracks.py, cases/elliptical_crack.py) on small
meshes: the linear elastic start bounded by energy principles, closed sliding flaws, wing cracks from
the flaw tips along the load, the point symmetry of the two-flaw scene, consistent outputs, bad input."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import ufl

from cases import cube_compression, elliptical_crack, two_inclined_cracks
from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.epm.contact import ContactParameters, contact_tractions, gap
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.epm.partition import flaw_cut
from rockfrac_fx.loading import Displacement, Face
from rockfrac_fx.materials.elastic import Elastic
from rockfrac_fx.materials.vmib import VMIBParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.stepping import LoadStepper, StepperOptions
from rockfrac_fx.validate import ParameterError

CASES = {"two_inclined_cracks": two_inclined_cracks, "elliptical_crack": elliptical_crack}
P = VMIBParameters()
NODES = ["--nodes", "9", "9", "9"]   # 2,560 tets, h = 1/8


def flaws_of(name, args):
    if name == "two_inclined_cracks":
        return two_inclined_cracks.inclined_flaws(args.nodes, args.flaw_length, args.angle,
                                                  tuple(args.bridge))
    return [elliptical_crack.inclined_ellipse(args.nodes, args.a, args.b, args.angle)]


def step(scene, fraction_step, steps=1):
    st = LoadStepper(scene,
                     StepperOptions(initial_step=fraction_step, max_step=fraction_step,
                                    min_step=fraction_step))
    report = st.run(max_steps=steps)
    assert len(report.records) == steps, report.failure
    return st


def elastic_stiffness(domain, name, args, contact):
    """Axial stiffness F/d of a linear elastic cube (Table 1's E, ν) with the case's mesh, flaws and
    supports and the given contact parameters."""
    epm = ElementPartition(domain, contact, flaws=flaws_of(name, args), grow=False)
    d = 1e-6
    scene = Scene(domain, Elastic(P.E, P.nu), cube_compression.centred_supports(),
                  [Displacement(Face("zmax"), 2, -d)], epm=epm)
    step(scene, 1.0)
    return scene.reactions()[0] / -d


@pytest.mark.parametrize("name", list(CASES))
def test_initial_response_is_elastic_between_energy_bounds(comm, name):
    """Before any growth the VMIB response is linear elastic: its axial stiffness F/d after one step of
    0.01 ε_t equals that of the same scene with linear elasticity (VMIB's linear limit is exact for the
    degree-9 rule, docs/design.md §3; at strains ≤ 0.1 ε_t the bond law's own nonlinearity c·κⁿ is ≤ 2e-5:
    held to 1e-4). By the minimum of potential energy under the same prescribed displacements (all
    energies convex and positively homogeneous of degree 2, so F·d = 2·min energy) that stiffness lies
    strictly between the open-slot cube (flaw cells at the residual bulk stiffness, no contact: a
    pointwise smaller energy) and the cube whose flaw cells keep their full bulk stiffness *and* the
    contact (a pointwise larger energy); the intact cube's E·L bounds nothing here (the 1 GPa/1 mm
    normal penalty is stiffer than a coarse cell). The bounds are checked strict by 0.1 %, and the
    closed flaws must carry compression: stiffer than the open slots."""
    case = CASES[name]
    args = case.parser().parse_args([*NODES, "--steps", "1", "--increment", "0.01"])
    scene = case.build(args, comm)
    total = -scene.total_load
    assert total == pytest.approx(0.01 * P.eps_t * 1.0, rel=1e-12)
    step(scene, 1.0)
    k = scene.reactions()[0] / -total
    domain = box_mesh(comm, (1.0, 1.0, 1.0), tuple(args.nodes))
    k_elastic = elastic_stiffness(domain, name, args, ContactParameters())
    k_open = elastic_stiffness(domain, name, args, ContactParameters(K_n=1e-30, K_s=0.0))
    k_full = elastic_stiffness(domain, name, args, ContactParameters(residual_bulk=1.0))
    assert k == pytest.approx(k_elastic, rel=1e-4)
    assert 1.001 * k_open < k < k_full / 1.001, (k_open, k, k_full)


@pytest.mark.parametrize("name", list(CASES))
def test_closed_flaws_carry_the_remote_normal_traction_and_slide_down_dip(comm, name):
    """Uniaxial compression σ = F/L² across an inclined frictionless flaw (β = 45°). A closed
    frictionless planar crack in an infinite body carries exactly the remote normal traction σ cos²β
    (slip on a plane induces no normal stress on it), so the contact's normal force equals
    σ cos²β·A_c within 25 % (the finite cube and the flaw's staircase of 24–190 cut cells; seen: 3 % for
    the two flaws, 16 % for the coarse ellipse); the faces close on average (area-weighted normal
    opening < 0; not cell by cell: in a 1|3-split cell, sliding reads partly as opening through
    the oblique gap vector); and the resolved shear σ sinβ cosβ acts down the dip, so the mean slip along
    the strike (y) is at most 2 % of that along the dip (zero by the flaw's mirror symmetry about the
    x–z plane; the 5-tet mesh is not mirror-symmetric, so a little is allowed)."""
    case = CASES[name]
    args = case.parser().parse_args([*NODES, "--steps", "1", "--increment", "0.01"])
    scene = case.build(args, comm)
    step(scene, 1.0)
    epm = scene.epm
    cells = epm.cells
    _, g, w_t = gap(scene.u, cells)
    t_n, _ = contact_tractions(scene.u, cells, epm.K_n, epm.K_s, epm.h)
    normal_force = compat.assemble_scalar(compat.form(cells.weight * t_n * scene.dx), comm)
    sigma = -scene.reactions()[0] / 1.0**2
    beta = np.radians(args.angle)
    assert normal_force == pytest.approx(sigma * np.cos(beta) ** 2 * cells.area(), rel=0.25)
    assert compat.assemble_scalar(compat.form(cells.weight * g * scene.dx), comm) < 0.0
    flaw = epm.flaws[0]
    along = [compat.assemble_scalar(compat.form(cells.weight * ufl.dot(w_t, ufl.as_vector(v.tolist()))
                                                * scene.dx), comm) for v in (flaw.axis, flaw.axis2)]
    assert abs(along[0]) > 0.0
    assert abs(along[1]) <= 0.02 * abs(along[0]), along


def rotated(points):
    """The 180° rotation about the y axis through the cube centre: (x, y, z) → (1 − x, y, 1 − z)."""
    return points * np.array([-1.0, 1.0, -1.0]) + np.array([1.0, 0.0, 1.0])


def test_wings_start_at_the_tips_along_the_load_symmetrically(comm):
    """Two inclined flaws (11³ nodes, h = 0.1) loaded to 1.2 ε_t in one step, then in steps of 0.1 ε_t
    until cells are first cut (seen: at 1.5 ε_t, 80 cells in one step, at all four tips):
    (1) every new cut cell's centroid lies within one cell diameter √3·h of a flaw tip (wings start at
    the tips, where the sliding flaw concentrates tension); (2) every new crack plane is closer to the
    load axis than the initial kink of a pure mode II crack (70.5° from the flaw plane, i.e. 25.5° from
    the axis for a 45° flaw) plus 5° for the mesh: |n·e_z| ≤ sin 30°; (3) the scene is invariant under the
    180° rotation about the y axis through the centre (mesh, flaws and supports), so the set of new cut
    cells is too, and each rotated normal is ± its partner's (to 1e-6: the fields agree to round-off)."""
    args = two_inclined_cracks.parser().parse_args(["--nodes", "11", "11", "11", "--steps", "30",
                                                    "--increment", "0.1"])
    scene = two_inclined_cracks.build(args, comm)
    epm = scene.epm
    before = epm.cells.count()
    # one step to 1.2 ε_t, then steps of 0.1 ε_t (what is asserted holds for whichever step cuts first)
    first = LoadStepper(scene,
                        StepperOptions(initial_step=0.4, max_step=0.4, min_step=0.4 / 64))
    assert not first.run(max_steps=1).failure
    st = LoadStepper(scene,
                     StepperOptions(initial_step=1 / 30, max_step=1 / 30, min_step=1 / 240))
    st.fraction, st.step = first.fraction, first.step
    while epm.cells.count() == before and st.fraction < 2 / 3 - 1e-12:
        report = st.run(max_steps=1)
        assert not report.failure, report.failure
    assert epm.cells.count() > before, "no growth within 2 ε_t"
    keys0 = compat.original_cell_index(scene.domain)[: epm.cells.n_owned]
    part = epm.cells.partition
    flaw_cells = set()
    for f in epm.flaws:   # the flaw cells, recomputed: cut by the plane, section centroid inside
        flaw_cells |= set(keys0[flaw_cut(epm.cells.vertices[: epm.cells.n_owned], f,
                                         length_scale=epm.length_scale).cells].tolist())
    keys = keys0[part.cells]
    new = ~np.isin(keys, list(flaw_cells))
    gathered = comm.allgather((epm.cells.vertices[part.cells[new]].mean(axis=1), part.normal[new]))
    centroids = np.concatenate([c for c, _ in gathered])
    normals = np.concatenate([n for _, n in gathered])
    assert len(centroids) == epm.cells.count() - before
    h = 0.1
    tips = []
    for f in epm.flaws:
        for s in (-1, 1):
            tips.append(f.center + s * f.half_lengths[0] * f.axis)
    tips = np.array(tips)
    off_line = centroids[:, None, :] - tips[None, :, :]
    off_line[..., 1] = 0.0                      # tip lines run along y (sawed through the thickness)
    distance = np.linalg.norm(off_line, axis=2).min(axis=1)
    assert distance.max() <= np.sqrt(3) * h, distance.max()
    assert np.abs(normals[:, 2]).max() <= np.sin(np.radians(30.0))
    image = rotated(centroids)
    match = np.linalg.norm(image[:, None, :] - centroids[None, :, :], axis=2)
    partner = match.argmin(axis=1)
    assert match.min(axis=1).max() <= 1e-9
    assert len(set(partner.tolist())) == len(centroids)
    rotated_normals = normals * np.array([-1.0, 1.0, -1.0])
    assert np.abs(np.abs(np.einsum("ij,ij->i", rotated_normals, normals[partner])) - 1.0).max() <= 1e-6


@pytest.mark.parametrize("name", list(CASES))
def test_case_outputs_agree_and_start_linear(comm, shared_tmp, name):
    """The case's main() on 7³ nodes, 3 steps of 0.005 ε_t·L: exit 0; summary.json, history.csv,
    cracks.pvd and the figures exist; the summary's steps, final displacement (−3·0.005 ε_t·L exactly)
    and cut cells agree with the history's rows; the force is compressive and, the flaws staying
    closed in the elastic range, proportional to the shortening (F_k = k·F_1 to 1e-4: contact is
    positively homogeneous, and the bond law's nonlinearity at 0.015 ε_t is below 1e-5)."""
    out = Path(shared_tmp) / name
    code = CASES[name].main(["--nodes", "7", "7", "7", "--steps", "3", "--increment", "0.005",
                             "--out", str(out)])
    assert code == 0
    comm.barrier()
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "history.csv") as f:
        rows = list(csv.DictReader(f))
    for file in ("cracks.pvd", "load_curve.png", "cracks.png"):
        assert (out / file).is_file(), file
    assert summary["completed"] and summary["steps"] == len(rows) == 3
    total = 3 * 0.005 * P.eps_t
    assert summary["final_displacement"] == pytest.approx(-total, rel=1e-12)
    assert float(rows[-1]["displacement"]) == pytest.approx(-total, rel=1e-12)
    assert int(rows[-1]["cut_cells"]) == summary["cut_cells"] > 0
    assert float(rows[-1]["crack_area"]) == pytest.approx(summary["crack_area"], rel=1e-12)
    force = np.array([float(r["force"]) for r in rows])
    assert np.all(force < 0)
    np.testing.assert_allclose(force / force[0], [1.0, 2.0, 3.0], rtol=1e-4)
    assert summary["peak_force"] == pytest.approx(abs(force).max(), rel=1e-12)


BAD = [
    ("two_inclined_cracks", ["--friction", "-1"], r"friction = -1\.0: .*\[0, 10\]"),
    ("two_inclined_cracks", ["--increment", "0"], r"increment = 0\.0: .*\(0, 1\]"),
    ("two_inclined_cracks", ["--angle", "90"], r"angle = 90\.0: .*\[10, 80\]"),
    ("two_inclined_cracks", ["--bridge", "0", "0.9"], r"bridge DZ = 0\.9"),
    ("two_inclined_cracks", ["--flaw-length", "0.6", "--bridge", "0.3", "0.3"],
     r"bridge/flaw-length: the lower"),
    ("elliptical_crack", ["--friction", "nan"], r"friction = nan"),
    ("elliptical_crack", ["--a", "0.5"], r"a = 0\.5: .*\(0, 0\.45\]"),
    ("elliptical_crack", ["--b", "0.45", "--nodes", "9", "9", "9"], r"semi-axes a = 0\.2, b = 0\.45"),
    ("elliptical_crack", ["--nodes", "2", "9", "9"], r"nodes \(x\) = 2"),
    # a mesh too coarse for the flaw names the nodes, not the flaw: h = L/(3 − 1) = 0.5 m exceeds the
    # default flaw length 0.2 and ellipse width 2b = 0.3
    ("two_inclined_cracks", ["--nodes", "3", "3", "3"], r"nodes = 3 3 3: cells of 0\.5 m are larger than"),
    ("elliptical_crack", ["--nodes", "3", "3", "3"], r"nodes = 3 3 3: cells of 0\.5 m are larger than"),
    # the bridge (−0.2, −0.2) runs down the dip of the 45° flaws: the upper flaw's centre lies
    # 0.2 − 0.2 sin 45° below the lower one's, on the same plane, the two overlapping
    ("two_inclined_cracks", ["--nodes", "8", "8", "8", "--bridge", "-0.2", "-0.2"],
     r"bridge = \(-0\.2, -0\.2\), flaw-length = 0\.2: the upper flaw's centre lies 0\.05858 m below"),
    # (−0.1, −0.1): the centres 0.2 − 0.1·√2 apart along the dip, under the flaw length, in planes
    # less than a cell (1/7 m) apart: they would cut the same cells
    ("two_inclined_cracks", ["--nodes", "8", "8", "8", "--bridge", "-0.1", "-0.1"],
     r"the flaws overlap along the dip .* under a cell \(0\.1429 m\)"),
    # a checkpoint interval beyond the steps would never write one
    ("two_inclined_cracks", ["--steps", "10", "--checkpoint-every", "11"],
     r"checkpoint-every = 11: .*\[0, 10\]"),
]


@pytest.mark.parametrize(("name", "argv", "message"), BAD)
def test_bad_input_names_the_option(tmp_path, name, argv, message):
    """Bad options raise ParameterError naming the option and its allowed range, before any mesh."""
    with pytest.raises(ParameterError, match=message):
        CASES[name].main([*argv, "--out", str(tmp_path / "bad")])
    assert not (tmp_path / "bad").exists()
