"""cases/two_horizontal_cracks.py (paper case 1) on a small mesh, until the cracks first grow."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI
from scipy.spatial import cKDTree

from cases.two_horizontal_cracks import L, main
from meshes.box import grid_spacing, mid_layer
from rockfrac_fx.materials.vmib import VMIBParameters
from rockfrac_fx.output import read_crack_sections
from rockfrac_fx.validate import ParameterError

# ny + nz even: the mesh is invariant under the scene's half-turn about the x axis. lebedev-14 integrates
# the elastic tensor exactly (degree 5 ≥ 4); 3 steps of 0.2 ε_t·L: the cracks first grow in the last
# (at 0.6 ε_t·L), and the run ends there instead of following the unstable growth past the peak.
# Displacement control: these tests read the first growth, which both controls reach alike (the
# post-peak path, which dissipation control traces cell by cell, is bench/path_following.py's).
NODES = (6, 8, 12)
ARGS = ["--nodes", *map(str, NODES), "--rule", "lebedev-14", "--steps", "3", "--increment", "0.2",
        "--control", "displacement"]


@pytest.fixture(scope="module")
def run(module_tmp):
    out = Path(module_tmp) / "two_horizontal_cracks"
    assert main([*ARGS, "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    history = np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None, encoding=None)
    return out, json.loads((out / "summary.json").read_text()), history


def first_growth(out: Path, history) -> tuple[np.ndarray, np.ndarray]:
    """Centroids and normals of the sections cut at the first step that cut cells."""
    step = int(history["step"][np.flatnonzero(history["changes"] > 0)[0]])
    c0, _ = read_crack_sections(out / "cracks" / "crack_0000.vtp")
    c, n = read_crack_sections(out / "cracks" / f"crack_{step:04d}.vtp")
    new = cKDTree(c0).query(c)[0] > 1e-9
    return c[new], n[new]


def test_first_growth_is_mode_one_from_the_tips(run):
    """The first new cuts extend the flaws in their own planes: each lies in the cell layer of a flaw
    plane and outside that flaw's interior (beyond a tip, one cell of slack), with a normal within
    10° of z (mode I: by the flaw's mirror symmetry the most tensile strain ahead of a tip is along z; the
    other crack and the coarse mesh turn it slightly)."""
    out, _, history = run
    centroids, normals = first_growth(out, history)
    assert len(centroids) > 0
    _, hy, hz = grid_spacing((L, L, L), NODES)
    crack_z = np.array([mid_layer(0.45, hz), mid_layer(0.55, hz)])   # the flaw planes, as the case puts them
    crack_y = np.array([0.4, 0.6])               # their centres; length 0.3 m
    nearest = np.argmin(np.abs(centroids[:, 2, None] - crack_z), axis=1)
    assert np.all(np.abs(centroids[:, 2] - crack_z[nearest]) < hz / 2)   # in the flaw's own cell layer
    assert np.all(np.abs(centroids[:, 1] - crack_y[nearest]) >= 0.15 - hy)
    assert np.abs(normals[:, 2]).min() >= np.cos(np.radians(10))


def test_first_growth_has_the_scene_half_turn_symmetry(run):
    """Mesh, flaws and loading are invariant under (x, y, z) → (x, L − y, L − z): so are the new cuts
    (centroids matched to 1e-9 m: round-off of the coordinates only)."""
    out, _, history = run
    centroids, _ = first_growth(out, history)
    turned = centroids * [1, -1, -1] + [0, L, L]
    assert cKDTree(centroids).query(turned)[0].max() < 1e-9


def test_outputs_agree(run):
    """The summary's crack, peak and milestones are the history's; the block is pulled (force > 0)."""
    _, summary, history = run
    assert np.all(history["force"][:3] > 0)
    assert summary["first_growth"]["step"] == history["step"][np.flatnonzero(history["changes"] > 0)[0]]
    assert summary["completed"]
    assert summary["cut_cells"] == history["cut_cells"][-1]
    assert summary["crack_area"] == pytest.approx(history["crack_area"][-1], rel=1e-12)
    assert summary["peak_force"] == pytest.approx(np.abs(history["force"]).max(), rel=1e-12)


def test_summary_records_the_crack_planes_it_used(run):
    """The planes are the mid-layers nearest to the requested ones (spacing 0.1 m about the centre):
    each half a cell off a node plane, within half a cell of its request, and symmetric about the
    centre (the half-turn); 1e-12: the coordinates' round-off."""
    _, summary, _ = run
    planes = np.array(summary["parameters"]["crack_planes_z"])
    hz = L / (NODES[2] - 1)
    layers = planes / hz - 0.5
    np.testing.assert_allclose(layers, np.round(layers), atol=1e-12)
    requested = L / 2 + np.array([-1, 1]) * summary["parameters"]["spacing"] / 2
    assert np.all(np.abs(planes - requested) <= hz / 2 + 1e-12)
    assert planes.sum() == pytest.approx(L, abs=1e-12)


def first_reaction(out: Path, platens: str) -> float:
    """The reaction of one load step of 0.01 ε_t·L on `platens`: linear to ~(0.01)⁴ (the bond law's
    departure from its tangent; the open flaws carry no contact)."""
    assert main(["--nodes", *map(str, NODES), "--rule", "lebedev-14", "--steps", "1", "--increment", "0.01",
                 "--control", "displacement", "--platens", platens, "--out", str(out / platens)]) == 0
    MPI.COMM_WORLD.barrier()
    history = np.genfromtxt(out / platens / "history.csv", delimiter=",", names=True, dtype=None,
                            encoding=None)
    return float(np.atleast_1d(history["force"])[-1])


def test_clamped_platens_stiffen_the_block_within_the_uniaxial_strain_bound(shared_tmp):
    """In the linear range the reaction is 2W/d with W the least energy over the admissible fields
    (Clapeyron). Clamping the faces in x and y shrinks that set, and the rollers' solution (its faces
    contract) is not in it: F_clamped > F_rollers. The field of uniaxial strain d/L with no lateral
    motion is admissible for both, and the flaws can only lower the energy of a field: F ≤ M A d/L,
    M = E(1 − ν)/((1 + ν)(1 − 2ν)) (lebedev-14 integrates the elastic tensor exactly). Margins: 1e-6
    relative, far above the solver's 1e-9 and the law's ~1e-8 nonlinearity at this strain."""
    out = Path(shared_tmp)
    rollers, clamped = first_reaction(out, "rollers"), first_reaction(out, "clamped")
    params = VMIBParameters()
    modulus = params.E * (1 - params.nu) / ((1 + params.nu) * (1 - 2 * params.nu))
    bound = modulus * L * L * (0.01 * params.eps_t * L) / L
    assert 0 < rollers < clamped * (1 - 1e-6)
    assert clamped < bound * (1 + 1e-6)


@pytest.mark.parametrize("option, value, named", [("--spacing", "0.05", "spacing"),
                                                   ("--increment", "0", "increment"),
                                                   ("--length", "0.5", "length")])
def test_bad_geometry_is_refused_with_the_parameter_named(option, value, named, shared_tmp):
    args = ["--nodes", *map(str, NODES), option, value, "--out", str(Path(shared_tmp) / "bad")]
    with pytest.raises(ParameterError, match=named):
        main(args)


@pytest.mark.parametrize("argv, message", [
    # cells of L/(3 − 1) = 0.5 m along y are longer than the 0.3 m cracks: the mesh is the culprit
    (["--nodes", "3", "3", "3"], r"nodes \(y\) = 3: cells of 0\.5 m along y are longer than the cracks"),
    # an overlap longer than the cracks would put the lower crack on the +y side of the upper one
    (["--nodes", "12", "12", "12", "--length", "0.1", "--overlap", "0.3"],
     r"overlap = 0\.3, length = 0\.1: the overlap must be at most the crack length"),
])
def test_bad_mesh_or_overlap_is_refused_naming_the_culprit(argv, message, shared_tmp):
    with pytest.raises(ParameterError, match=message):
        main([*argv, "--out", str(Path(shared_tmp) / "bad")])
