"""cases/hydraulic_fractures.py (paper case 4) on a small mesh: under pressure control up to the pressure of
the first growth, under volume control through the breakdown."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI
from stepped_runs import on_all_ranks_and_one

from cases.hydraulic_fractures import main
from rockfrac_fx import checkpoint
from rockfrac_fx.validate import ParameterError

# nx + ny even: the mesh is invariant under the half-turn about the vertical axis that swaps the outer
# fractures. lebedev-14 integrates the VMIB elastic tensor exactly (degree 5 ≥ 4). Seven steps of 1 MPa
# stay below the pressure at which the first cell is cut (8 MPa on this mesh) but damage the rock.
NODES = ("8", "12", "8")
ARGS = ["--nodes", *NODES, "--radius", "0.3", "--spacing", "0.3", "--rule", "lebedev-14",
        "--steps", "7", "--pressure-step", "1e6"]


@pytest.fixture(scope="module")
def history(module_tmp):
    out = Path(module_tmp) / "hydraulic_fractures"
    assert main([*ARGS, "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"]
    return np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None, encoding=None)


def test_outer_fractures_are_mirror_images(history):
    """The half-turn maps the lower fracture onto the upper one: equal opening volumes (1e-9 relative:
    the solves' round-off, amplified a little by the bond softening) and equal damaged-cell counts."""
    np.testing.assert_allclose(history["volume_lower"], history["volume_upper"], rtol=1e-9)
    np.testing.assert_array_equal(history["damaged_lower"], history["damaged_upper"])


def test_middle_fracture_is_shadowed_by_its_neighbours(history):
    """Stress shadow: the pressure in the outer fractures compresses the middle one from both sides, so at
    every pressure it opens less, and the rock at its front starts to soften later (bond integrity < 0.9,
    uncut cells), than the outer ones (the paper: "the exterior fractures propagate faster"). Softening
    must appear by the last step."""
    assert np.all(history["volume_middle"] > 0)
    assert np.all(history["volume_middle"] < history["volume_lower"])
    assert np.all(history["damaged_middle"] <= history["damaged_lower"])
    assert history["damaged_lower"][-1] > history["damaged_middle"][-1]


def test_slabs_partition_the_crack(history):
    """The slabs partition the block, so the per-fracture opening volumes (opening_volume restricted to a
    region) add up to the whole crack's, and the areas to the crack area (1e-12: summation order)."""
    volumes = history["volume_lower"] + history["volume_middle"] + history["volume_upper"]
    np.testing.assert_allclose(volumes, history["volume_total"], rtol=1e-12)
    areas = history["area_lower"] + history["area_middle"] + history["area_upper"]
    np.testing.assert_allclose(areas, history["crack_area"], rtol=1e-12)


@pytest.fixture(scope="module")
def injected(module_tmp, history):
    """The same scene under volume control, in steps of 1/7 of the volume the pressure-controlled run
    reached at 7 MPa, for 10 steps: past the breakdown (first cuts near 8 MPa on this mesh)."""
    out = Path(module_tmp) / "hydraulic_fractures_volume"
    assert main([*volume_args(history), "--checkpoint-every", "7", "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    return np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None, encoding=None)


def volume_args(history) -> list[str]:
    volume_step = history["volume_total"][-1] / 7
    return [*ARGS[:-4], "--control", "volume", "--steps", "10", "--volume-step", repr(float(volume_step))]


def test_volume_control_finds_the_pressure_of_pressure_control(history, injected):
    """Two controls, one equilibrium: at the volume the pressure-controlled run reached at 7 MPa, the
    volume-controlled run (the pressure an unknown of the bordered Newton) finds 7 MPa. Loading is
    monotonic, so the bond history is the current state whatever the steps (1e-6: Newton's rtol 1e-9
    times the softening's conditioning, and the different intermediate steps of the two paths)."""
    assert injected["pressure"][6] == pytest.approx(history["pressure"][-1], rel=1e-6)
    np.testing.assert_allclose(injected["volume_middle"][6], history["volume_middle"][-1], rtol=1e-6)


def test_volume_control_holds_the_injected_volume(injected):
    """The constraint bᵀu = V is linear and enforced by every update: the opening volume of the
    pressurised cracks equals the injected volume of each step (1e-9: round-off), while the pressure,
    an unknown, is positive."""
    np.testing.assert_allclose(injected["volume_total"], injected["load"], rtol=1e-9)
    assert np.all(injected["pressure"] > 0)


def test_breakdown_drops_the_pressure(injected):
    """Breakdown: up to the first cut beyond the flaws the pressure rises with the injected volume; the
    step that cuts drops it (a longer crack is more compliant, so the same fluid needs less pressure),
    which pressure control cannot follow. The drop must exceed the solver tolerance by far (5 %)."""
    grown = injected["cut_cells"] > injected["cut_cells"][0]
    assert grown.any(), "no growth: the injected volume stayed below breakdown"
    first = int(np.argmax(grown))
    assert first > 0
    before = injected["pressure"][:first]
    assert np.all(np.diff(before) > 0)
    assert injected["pressure"][first] < 0.95 * before.max()


def test_propagation_after_breakdown_stays_physical(injected, module_tmp):
    """After the breakdown the fluid keeps driving the outer fractures at a pressure of the breakdown's
    order (well above zero: the cut cells never form a band whose vertices only cut cells hold, which a
    pressure would open almost for free), the injection compliance stays within 1e3 × the elastic one
    (a crack would have to grow tenfold in radius, more than the block holds), so no mechanism is
    flagged, and the middle fracture, shadowed, does not grow."""
    summary = json.loads((Path(module_tmp) / "hydraulic_fractures_volume" / "summary.json").read_text())
    assert summary["mechanism"] is None
    grown = injected["cut_cells"] > injected["cut_cells"][0]
    assert grown.sum() >= 2
    peak = injected["pressure"][~grown].max()
    assert np.all(injected["pressure"][grown] > 0.25 * peak)
    assert np.all(injected["compliance_growth"] <= 1e3)
    assert injected["area_lower"][-1] > injected["area_lower"][0]
    np.testing.assert_allclose(injected["area_middle"], injected["area_middle"][0], rtol=1e-12)


def cut_steps(path: Path) -> np.ndarray:
    """The cut step of every section of a crack_NNNN.vtp, sorted."""
    import pyvista as pv

    return np.sort(np.asarray(pv.read(str(path)).cell_data["cut_step"]))


def test_crack_files_record_the_step_that_cut_each_cell(injected, module_tmp):
    """Each section carries the step that cut it: the flaws (crack_0000.vtp's sections) step 0, and in
    the last crack file, for every recorded step s, the sections cut at steps ≤ s number the history's
    cut_cells of step s (the two are counted independently: the history from the cut cells' count after
    the step, the files from the stamps)."""
    out = Path(module_tmp) / "hydraulic_fractures_volume"
    flaws = cut_steps(out / "cracks" / "crack_0000.vtp")
    np.testing.assert_array_equal(flaws, 0)
    last = cut_steps(sorted((out / "cracks").glob("crack_*.vtp"))[-1])   # written at steps that cut
    assert np.count_nonzero(last == 0) == len(flaws)
    counted = [np.count_nonzero(last <= s) for s in injected["step"]]
    np.testing.assert_array_equal(counted, injected["cut_cells"])
    assert last.max() > 0


def test_volume_control_restarts_with_its_pressure(history, injected, module_tmp):
    """A restart from the last checkpoint (every 7 steps: step 7, or 14 where the stepper cut back on
    the way) redoes every step after it as the uninterrupted run did (its history holds the new steps):
    the same steps and cuts, the same pressures, volumes and compliances (1e-12: the checkpoint holds
    the displacement, the bond history, the cut cells, the pressure, the reference compliance and the
    force scale exactly, and the solves are reproducible on any rank count — solver.py, "lu"), and the
    same mechanism flag. On every rank count: on 3 or more ranks it failed while PETSc summed the
    off-process contributions of the tangent in the order their messages arrived; `FormMatrix` sums
    them in a fixed order (docs/reliability.md)."""
    first = Path(module_tmp) / "hydraulic_fractures_volume"
    out = Path(module_tmp) / "hydraulic_fractures_volume_restart"
    assert main([*volume_args(history), "--restart", str(first), "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    again = np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None, encoding=None)
    saved = checkpoint.read_state(first / "checkpoint")["step"]
    after = injected[injected["step"] > saved]
    assert len(after) >= 1, "the checkpoint should precede the last step"
    for column in ("step", "newton_iterations", "cutbacks", "changes", "cut_cells"):
        np.testing.assert_array_equal(again[column], after[column], err_msg=column)
    for column in ("load", "pressure", "volume_lower", "volume_middle", "compliance_growth"):
        np.testing.assert_allclose(again[column], after[column], rtol=1e-12, err_msg=column)
    flags = [json.loads((d / "summary.json").read_text())["mechanism"] for d in (first, out)]
    assert flags[0] == flags[1]
    final = [cut_steps(sorted((d / "cracks").glob("crack_*.vtp"))[-1]) for d in (first, out)]
    np.testing.assert_array_equal(final[1], final[0])         # the checkpoint carries the cut steps


@pytest.mark.parametrize("option, value, named", [("--spacing", "0.1", "spacing"),
                                                   ("--radius", "0.1", "radius"),
                                                   ("--pressure-step", "-1", "pressure-step"),
                                                   ("--control", "rate", "control"),
                                                   ("--volume-step", "0", "volume-step"),
                                                   # the end of a run whose pressure falls: dissipation
                                                   ("--end-force", "0.5",
                                                    "end-force = 0.5: --control pressure does not use"),
                                                   # ARGS control the pressure: a volume step is unused
                                                   ("--volume-step", "1e-7",
                                                    "volume-step = 1e-07: --control pressure does not use"),
                                                   # and under volume control ARGS' pressure step is
                                                   ("--control", "volume",
                                                    "pressure-step = 1000000.0: --control volume does not"),
                                                   # the disc's edge 0.05 m from the x, z faces, under
                                                   # half a cell (1/14 m) on 8 nodes
                                                   ("--radius", "0.45", "radius = 0.45: the disc's edge"),
                                                   # outer planes in the layers at the y faces (12 nodes)
                                                   ("--spacing", "0.66", "spacing = 0.66: the outer"),
                                                   ("--pressure-step", "1e300", r"pressure-step = 1e\+300"),
                                                   # 2e4 steps of 1 MPa: a final 2e10 Pa above 1e10 Pa
                                                   ("--steps", "20000", "final pressure"),
                                                   # ARGS' 7 steps: a checkpoint every 8 is never written
                                                   ("--checkpoint-every", "8",
                                                    r"checkpoint-every = 8: .*\[0, 7\]")])
def test_bad_input_is_refused_with_the_parameter_named(option, value, named, shared_tmp):
    """A fracture closer than two cell layers to its neighbour, under two cells across, or a negative
    pressure step: refused before any mesh is built, naming the parameter."""
    with pytest.raises(ParameterError, match=named):
        main([*ARGS, option, value, "--out", str(Path(shared_tmp) / "bad")])


@pytest.mark.parametrize("nodes, spacing, message", [
    # cells of 1/3 m along x and z: a radius two cells across (0.67 m) cannot keep half a cell from the
    # faces of the 1 m block, whatever the radius: the nodes are named (not "a larger radius")
    (("4", "12", "4"), "0.3", r"nodes \(x, z\) = 4, 4: .*use at least 6 nodes"),
    # layers of 0.5 m along y: no spacing keeps two layers between fractures and one at the faces
    (("8", "4", "8"), "0.3", r"nodes \(y\) = 4: .*use at least 7 nodes"),
    # layers of 1.5/19 m: the outer fractures at 0.75 ∓ 0.7 m fall in the layers at the y faces
    (("8", "20", "8"), "0.7", r"spacing = 0\.7: the outer fractures .* within one cell"),
])
def test_mesh_too_coarse_names_the_culprit(nodes, spacing, message, shared_tmp):
    with pytest.raises(ParameterError, match=message):
        main([*ARGS, "--nodes", *nodes, "--spacing", spacing, "--out", str(Path(shared_tmp) / "bad")])


@pytest.mark.serial
def test_volume_control_restarts_on_another_rank_count(history, injected, module_tmp):
    """The 1-rank volume-controlled run's last checkpoint resumed on 2 ranks (a subprocess under
    mpirun; the checkpoint is keyed by original node and cell indices, docs/design.md §9): the steps
    after it are the uninterrupted 1-rank run's — the same steps, Newton iterations and cut cells, and
    the pressures and opening volumes to 1e-12 (another partition sums in another order: round-off,
    measured 4e-16; over many steps it could grow with the softening's conditioning, which is why the
    same-rank restart test, not this one, holds a long path)."""
    root = Path(__file__).resolve().parents[1]
    first = Path(module_tmp) / "hydraulic_fractures_volume"
    out = Path(module_tmp) / "hydraulic_fractures_volume_2ranks"
    cmd = ["mpirun", "-n", "2", sys.executable, str(root / "cases" / "hydraulic_fractures.py"),
           *volume_args(history), "--restart", str(first), "--out", str(out)]
    done = subprocess.run(cmd, cwd=root, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    again = np.atleast_1d(np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None,
                                        encoding=None))
    saved = checkpoint.read_state(first / "checkpoint")
    assert saved["ranks"] == 1
    after = injected[injected["step"] > saved["step"]]
    assert len(after) >= 1
    for column in ("step", "newton_iterations", "cutbacks", "cut_cells"):
        np.testing.assert_array_equal(again[column], after[column], err_msg=column)
    for column in ("pressure", "volume_lower", "volume_middle"):
        np.testing.assert_allclose(again[column], after[column], rtol=1e-12, err_msg=column)


@pytest.fixture(scope="module")
def dissipated(module_tmp):
    """The scene of `history` under dissipation control: pressure steps of 1 MPa to 12 MPa until a step
    dissipates 1 % of its work, then steps of prescribed dissipation with the pressure an unknown, for
    24 steps in all: through the breakdown (first cuts near 7.8 MPa on this mesh)."""
    out = Path(module_tmp) / "hydraulic_fractures_dissipation"
    assert main([*dissipation_args(), "--checkpoint-every", "10", "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    return np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None, encoding=None)


def dissipation_args() -> list[str]:
    return [*ARGS[:-4], "--control", "dissipation", "--steps", "12", "--pressure-step", "1e6",
            "--max-steps", "24"]


def test_dissipation_control_follows_the_breakdown(history, dissipated):
    """Until it switches, the run is pressure control: its load steps are the pressure-controlled run's
    (1e-12: the same solves). Past the peak pressure it follows the branch pressure control cannot:
    a later state has less pressure (under 0.9 × the peak, far beyond the solver tolerance) and more
    opening volume than the peak's, the fracture having grown."""
    load = dissipated["control"] == "load"
    first = int(np.argmin(load))
    assert first > 0 and not load[first]
    np.testing.assert_allclose(dissipated["pressure"][:first], 1e6 * np.arange(1, first + 1), rtol=1e-12)
    n = min(first, len(history))
    np.testing.assert_allclose(dissipated["volume_middle"][:n], history["volume_middle"][:n], rtol=1e-12)
    peak = int(np.argmax(dissipated["pressure"]))
    later = np.arange(len(dissipated)) > peak
    below = later & (dissipated["pressure"] < 0.9 * dissipated["pressure"][peak])
    assert np.any(below & (dissipated["volume_total"] > dissipated["volume_total"][peak]))
    assert dissipated["cut_cells"][-1] > dissipated["cut_cells"][peak]


def test_the_pressure_path_dissipates_by_its_work_pair(dissipated):
    """The work pair of the pressure path is (p, V), V the pressurised opening volume: every step that
    cut nothing dissipated ½(p₀V − V₀p) of the recorded pressures and opening volumes (history's
    volume_total, integrated by its own form; to 1e-10 of the stored energy ½pV, the round-off of the
    difference of two products), and that is positive from the switch on (the second law; an elastic
    step dissipates nothing, up to the same round-off)."""
    p, V = dissipated["pressure"], dissipated["volume_total"]
    expected = 0.5 * (p[:-1] * V[1:] - V[:-1] * p[1:])
    clean = dissipated["changes"][1:] == 0
    scale = 1e-10 * p[1:] * V[1:]
    np.testing.assert_array_less(np.abs(dissipated["dissipation_step"][1:] - expected)[clean], scale[clean])
    by_dissipation = dissipated["control"] == "dissipation"
    assert np.all(dissipated["dissipation_step"][by_dissipation] > 0)


def test_the_pressure_path_restarts_on_its_path(dissipated, module_tmp):
    """A restart from the last checkpoint (step 20) redoes the steps after it as the uninterrupted run
    did: the same controls, Newton iterations and cuts, the same pressures (1e-12, as the
    volume-controlled restart: the checkpoint holds the stepper's mode and Δτ, the pressure and the
    path predictor)."""
    first = Path(module_tmp) / "hydraulic_fractures_dissipation"
    out = Path(module_tmp) / "hydraulic_fractures_dissipation_restart"
    after = dissipated[dissipated["step"] > checkpoint.read_state(first / "checkpoint")["step"]]
    assert len(after) >= 1
    args = [*dissipation_args()[:-1], str(len(after))]          # --max-steps: to the run's last step
    assert main([*args, "--restart", str(first), "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    again = np.atleast_1d(np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None,
                                        encoding=None))
    for column in ("step", "control", "newton_iterations", "cut_cells"):
        np.testing.assert_array_equal(again[column], after[column], err_msg=column)
    for column in ("pressure", "volume_total", "dissipation_total"):
        np.testing.assert_allclose(again[column], after[column], rtol=1e-12, err_msg=column)


def test_dissipation_control_refuses_a_volume_step(shared_tmp):
    with pytest.raises(ParameterError, match="volume-step = 1e-07: --control dissipation does not use"):
        main([*dissipation_args(), "--volume-step", "1e-7", "--out", str(Path(shared_tmp) / "bad")])


@pytest.mark.parallel
def test_pressure_path_on_all_ranks_equals_one_rank(comm):
    """The dissipation-controlled pressure path on all ranks and on COMM_SELF (in this process; Δτ not
    adapted to the Newton iterations, which may differ by one between runs apart at round-off): the
    same controls and cut cells step by step up to and including the first step that grows the cracks,
    and the pressures equal to 1e-6 of the peak (LU on both; Newton's rtol 1e-9 amplified by the
    softening rims' conditioning, as for the bar's and the demo's paths). Not beyond it: from the
    state a cut leaves, round-off decides whether a step reloads under load control (seen: the runs
    part two steps after the breakdown; docs/reliability.md)."""
    from cases import hydraulic_fractures

    parallel, serial = on_all_ranks_and_one(comm, hydraulic_fractures, dissipation_args(), 40, lambda r, s: (
        r.control, s.epm.cells.count(), float(s.epm.pressure.value)))
    grown = [i for i, r in enumerate(serial) if r[1] > serial[0][1]]
    assert grown and "dissipation" in {r[0] for r in serial[:grown[0]]}, "no growth under dissipation control"
    n = grown[0] + 1
    assert [r[:2] for r in parallel[:n]] == [r[:2] for r in serial[:n]]
    peak = max(r[2] for r in serial)
    np.testing.assert_allclose([r[2] for r in parallel[:n]], [r[2] for r in serial[:n]], rtol=0,
                               atol=1e-6 * peak)
