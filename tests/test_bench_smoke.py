"""Smoke tests of the sphere-rule and VMIB-assembly benchmarks (`bench/sphere_rules.py --quick` and
`bench/vmib_assembly.py --quick` into a temporary directory), and the extrapolation of the paper-size
runs (`bench/paper_cases.py`) and the hydraulic paper runs' comparison on synthetic histories, the
crack panel's projection, the placing of grown sections round a flaw's rim (`bench/flaw_rim.py`), and
the scenes of `bench/crack_band_peaks.py`'s meshes.

Serial only (it times assemblies; the assembly bench compiles forms with a fresh JIT cache); ~15-30 s
once the point laws of its three small rules are in the JIT cache.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]


def _bench_module(name: str = "sphere_rules"):
    spec = importlib.util.spec_from_file_location(f"bench_{name}", REPO / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module            # a dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


@pytest.mark.serial
def test_sphere_rules_quick(tmp_path):
    bench = _bench_module()
    # --warm-cache: the rules' forms from the JIT cache. The compile timing with a fresh cache per rule
    # (`make bench`) would add ~15 s here; test_vmib_assembly_quick times fresh compiles (its own code).
    assert bench.main(["--quick", "--warm-cache", "--out-dir", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "sphere_rules.json").read_text())
    assert (tmp_path / "sphere_rules.md").read_text().startswith("# Sphere rules")
    assert (tmp_path / "sphere_rules.png").stat().st_size > 10_000

    for key in ("date", "machine", "parameters", "config", "references", "rules", "runtime_s"):
        assert key in res
    assert res["machine"]["dolfinx"].startswith("0.9")
    for path in bench.PATHS:
        ref = res["references"][path]
        assert ref["peak_stress"] > 0.0
        assert ref["convergence"] < 1e-4, f"{path}: reference not converged ({ref['convergence']:.1e})"
    assert [r["name"] for r in res["rules"]] == bench.QUICK_RULES
    for row in res["rules"]:
        assert {"name", "directions", "degree", "accuracy", "speed"} <= set(row)
        for path in bench.PATHS:
            entry = row["accuracy"]["paths"][path]
            for key in ("peak_stress", "error", "refinement", "numpy_twin_discrepancy"):
                assert key in entry
            # the NumPy transcription that evaluates the references reproduces the compiled UFL law
            assert entry["numpy_twin_discrepancy"] < 1e-8, (row["name"], path)
            # the peak is resolved far better than the rule error it measures
            assert entry["refinement"] < 0.1 * abs(entry["error"]), (row["name"], path)
            if path in bench.UNIAXIAL:
                assert entry["anisotropy"] >= 0.0
                assert set(entry["directions"]) == set(bench.QUICK_DIRECTIONS)
        speed = row["speed"]
        for key in ("median_s", "elastic_median_s", "ratio_to_elastic", "ns_per_cell_direction", "compile"):
            assert key in speed
        assert len(speed["assembly_s"]) >= 5
        assert speed["median_s"] > 0.0 and speed["ratio_to_elastic"] > 0.0
        assert speed["compile"]["seconds"] > 0.0


@pytest.mark.serial
def test_vmib_assembly_quick(tmp_path):
    bench = _bench_module("vmib_assembly")
    assert bench.main(["--quick", "--out-dir", str(tmp_path)]) == 0
    res = json.loads((tmp_path / "vmib_assembly.json").read_text())
    assert (tmp_path / "vmib_assembly.md").read_text().startswith("# VMIB assembly")
    assert [r["name"] for r in res["rules"]] == bench.QUICK_RULES
    for row in res["rules"]:
        speed = row["speed"]
        assert all(speed["ns_per_cell_direction"][key] > 0.0 for key in ("form", "expression", "elastic"))
        assert max(speed["agreement"].values()) < 1e-12      # the two paths assemble the same
    assert res["load_step_agreement"] < 1e-8 and set(res["compile"]) == set(bench.PATHS)


@pytest.mark.serial
def test_paper_case_discarded_time_counts_the_rows_that_record_it(monkeypatch):
    """bench/paper_cases.py's account of the rolled-back attempts, on a history resumed at step 2 by a
    version that records them (steps 1–2 empty): over steps 3–5 only, 3 attempts, 6 s of their 12 s of
    wall time (exact binary fractions), 1 redo with MUMPS; none recorded: None."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    cases = _bench_module("paper_cases")
    empty = {"discarded": "", "discarded_s": "", "direct_retries": ""}
    rows = [{"step": "1", "wall_s": "100.0", **empty}, {"step": "2", "wall_s": "100.0", **empty},
            {"step": "3", "wall_s": "2.0", "discarded": "0", "discarded_s": "0.0", "direct_retries": "0"},
            {"step": "4", "wall_s": "8.0", "discarded": "3", "discarded_s": "6.0", "direct_retries": "1"},
            {"step": "5", "wall_s": "2.0", "discarded": "0", "discarded_s": "0.0", "direct_retries": "0"}]
    assert cases.discarded_time(rows) == {"from_step": 3, "steps": 3, "attempts": 3, "s": 6.0,
                                          "share_of_wall": 0.5, "direct_retries": 1}
    assert cases.discarded_time(rows[:2]) is None
    assert cases.discarded_time([{"step": "1", "wall_s": "1.0"}]) is None   # a history before the columns


@pytest.mark.serial
def test_paper_case_wall_time_says_when_the_run_stopped_without_converging(monkeypatch, tmp_path):
    """bench/summary.py's `paper_case_wall_s` of a run that stopped with exit 3: its own time plus the
    extrapolation (100 + 20 s), extrapolated, and the basis says that it stopped; a run that stopped
    for time (no failure) does not say so."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    summary = _bench_module("summary")
    monkeypatch.setattr(summary, "RESULTS", tmp_path)
    extrapolation = {"wall_s": 20.0, "lower_bound": False, "basis": "the rate"}
    run = {"case": "two_horizontal_cracks", "steps": 7, "completed": False, "end": "", "wall_s": 100.0,
           "extrapolation": extrapolation, "failure": "step 8: no convergence"}
    (tmp_path / "two_horizontal_cracks_paper.json").write_text(json.dumps(run))
    known = summary.paper_cases()["two_horizontal_cracks"]
    assert (known["wall_s"], known["extrapolated"]) == (120.0, True)
    assert "stopped there without converging (exit 3" in known["basis"]
    (tmp_path / "two_horizontal_cracks_paper.json").write_text(json.dumps({**run, "failure": None}))
    assert "stopped" not in summary.paper_cases()["two_horizontal_cracks"]["basis"]


def test_paper_case_extrapolation_follows_the_runs_rate(monkeypatch):
    """bench/paper_cases.py's extrapolation of a run that has not ended: on a synthetic history whose
    load fraction grows by exactly 0.005 per step from 0.4 (61 steps: λ = 0.705 at the last), 59 steps
    remain to λ = 1, at the mean wall time of the window (steps alternating 2 s and 4 s: 3 s), and with
    no growth it is a lower bound; a crack growing 0.002 m² per step is 1 − 0.12 m² short of one
    section of 1 m²: 440 steps; with one section grown the reaction's fall to 1 % paces the run
    (below; each paced alone: the later of the two is the estimate); a load fraction that does not
    rise, or falls after the peak (the rate is taken after it), gives no extrapolation; past the peak
    a compression run is paced by half-window means, not while their λ is below the peak's, and ends
    at the earlier of λ = 1 and the reaction's fall (below). Tolerance 1e-9 relative: sums of 60
    terms, round-off only."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))      # its sibling modules
    cases = _bench_module("paper_cases")
    k = np.arange(1, 62, dtype=float)
    num = {"step": k, "lambda": 0.4 + 0.005 * k, "wall_s": np.where(k % 2 == 0, 2.0, 4.0),
           "force": np.ones_like(k)}      # a reaction that does not fall paces nothing
    load = cases.CASES["two_inclined_cracks"]
    ext = cases.extrapolate(load, num, np.zeros_like(k), 0)
    assert ext["steps_to_end"] == pytest.approx(59.0, rel=1e-9)
    assert ext["wall_s"] == pytest.approx(59.0 * 3.0, rel=1e-9)
    assert ext["lower_bound"] is True and ext["extrapolated"]     # JSON-serialisable Python bools
    separation = cases.CASES["two_horizontal_cracks"]
    grown = 0.002 * (k - 1)
    ext = cases.extrapolate(separation, num, grown, 0)
    assert ext["steps_to_end"] == pytest.approx((1.0 - 0.12) / 0.002, rel=1e-9)
    assert ext["lower_bound"] is False
    # one section grown and still carrying: past its peak at step 1 the reaction is 0.5 − 0.002 (k − 1)
    # of it under saw-teeth of ±0.05 (period 2: the half-window means over steps 2–31 and 32–61
    # cancel them), so it falls 0.002 a step from 0.5 − 0.002 × 45.5, the second half's mean, to 0.01
    share = np.where(k == 1, 1.0, 0.5 - 0.002 * (k - 1) + np.where(k % 2 == 0, 0.05, -0.05))
    carrying = {**num, "force": 100.0 * share}
    ext = cases.extrapolate(separation, carrying, np.full_like(k, 1.2), 0, end_force=0.01)
    assert ext["steps_to_end"] == pytest.approx((0.5 - 0.002 * 45.5 - 0.01) / 0.002, rel=1e-9)
    assert "fall of the reaction" in ext["basis"]
    assert cases.extrapolate(load, {**num, "lambda": np.full_like(k, 0.5)}, np.zeros_like(k), 0) is None
    falling = {**num, "lambda": np.where(k < 50, 0.01 * k, 0.49 - 0.001 * (k - 49))}
    assert cases.extrapolate(load, falling, np.zeros_like(k), 48) is None      # past its peak
    # a compression run past its peak (step 1) whose λ climbs 0.005 a step under saw-teeth of ±0.05:
    # half-window means (steps 2–31 and 32–61) cancel the teeth, so λ is 0.4 + 0.005 × 45.5 and 74.5
    # steps short of 1 (end-to-end over the window a tooth would move the estimate by 0.1/0.005 steps)
    teeth = np.where(k % 2 == 0, 0.05, -0.05)
    climbing = {**num, "lambda": 0.4 + 0.005 * (k - 1) + teeth, "force": np.where(k == 1, 1.0, 0.99)}
    ext = cases.extrapolate(load, climbing, np.full_like(k, 0.3), 0)
    assert ext["steps_to_end"] == pytest.approx(74.5, rel=1e-9)
    assert "load-fraction growth" in ext["basis"] and ext["lower_bound"] is False
    # ... and whose reaction falls 0.01 a step from 0.9 of its peak: it reaches 1 % of the peak after
    # (0.9 − 0.455 − 0.01)/0.01 = 43.5 steps, before λ reaches 1: the run ends there, the earlier end
    share = np.where(k == 1, 1.0, 0.9 - 0.01 * (k - 1) + teeth)
    ext = cases.extrapolate(load, {**climbing, "force": 100.0 * share}, np.full_like(k, 0.3), 0,
                            end_force=0.01)
    assert ext["steps_to_end"] == pytest.approx(43.5, rel=1e-9)
    assert "fall of the reaction" in ext["basis"]
    # the same climb 0.3 below the peak's λ (0.35 at step 1): the window is a reloading tooth whose
    # mean (0.3275) has not come back to the peak's load, and λ paces nothing
    below = {**climbing, "lambda": climbing["lambda"] - np.where(k == 1, 0.0, 0.3)}
    assert cases.extrapolate(load, below, np.full_like(k, 0.3), 0) is None


@pytest.mark.serial
def test_flaw_rim_places_sections_in_the_flaws_frame(monkeypatch):
    """bench/flaw_rim.py on a synthetic crack: an elliptical flaw (a = 0.2 m down a 45° dip, b = 0.15 m
    along y) as a fan of triangles whose rim points are spaced evenly in angle, so the vertices' centroid
    is the ellipse's centre and their extents are a and b; and two grown triangles centred 1.1 a beyond
    the upper tip on a vertical plane and 1.2 b beyond the +y side tip, 0.01 m off the flaw's plane.
    Their placement (s/a, t/b, h, θ, normal) is the construction's to round-off (1e-12: a few products
    of numbers of order one)."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    rim = _bench_module("flaw_rim")
    centre, a, b = np.array([0.49, 0.5, 0.51]), 0.2, 0.15
    dip, strike = np.array([-1.0, 0.0, 1.0]) / np.sqrt(2.0), np.array([0.0, 1.0, 0.0])
    normal = np.cross(strike, dip)
    phi = np.linspace(0.0, 2 * np.pi, 24, endpoint=False)
    edge = centre + a * np.cos(phi)[:, None] * dip + b * np.sin(phi)[:, None] * strike
    flaw = [np.array([centre, edge[k], edge[(k + 1) % 24]]) for k in range(24)]
    spokes = np.array([[0.0, 1.0, 0.0], [0.0, -0.5, 0.75**0.5], [0.0, -0.5, -(0.75**0.5)]])  # sum to 0
    upper = centre + 1.1 * a * dip + 0.01 * spokes               # on the plane x = const: normal x
    side = centre + 1.2 * b * strike + 0.01 * normal + 0.01 * spokes[:, [1, 0, 2]]     # plane y = const
    frame, rows = rim.rim_positions([side, *flaw, upper], np.array([9, *[0] * 24, 5]))
    np.testing.assert_allclose(frame["centre"], centre, atol=1e-12)
    np.testing.assert_allclose([frame["a"], frame["b"]], [a, b], atol=1e-12)
    np.testing.assert_allclose(rows[:, 0], [5, 9])                        # sorted by step
    np.testing.assert_allclose(rows[0, 1:5], [1.1, 0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rows[0, 5:], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(rows[1, 1:5], [0.0, 1.2, 0.01, 90.0], atol=1e-12)
    np.testing.assert_allclose(np.abs(rows[1, 5:]), [0.0, 1.0, 0.0], atol=1e-12)  # n_x = 0: either sign


@pytest.mark.serial
def test_crack_panel_projects_a_view_along_an_axis(monkeypatch):
    """bench/paper_runs.py's crack panel: a view along y ((elev, azim) = (0, -90)) is the projection onto
    the x–z plane, so each polygon's drawn vertices are its (x, z) coordinates exactly; the grown
    sections come in the order of their cut step and the flaws (step ≤ 0) over them; and an oblique
    view is a 3D panel. Exact comparison: the projection selects coordinates, no arithmetic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.syspath_prepend(str(REPO / "bench"))
    runs = _bench_module("paper_runs")
    rng = np.random.default_rng(3)
    polygons = [rng.random((n, 3)) for n in (3, 4, 5)]
    steps = np.array([7, 0, 2])
    fig = plt.figure()
    ax = runs.crack_panel(fig, 2, polygons, steps, ("x", "y", "z"), (0, -90))
    assert not hasattr(ax, "zaxis") and (ax.get_xlabel(), ax.get_ylabel()) == ("x", "z")
    paths = ax.collections[0].get_paths()
    for path, i in zip(paths, (2, 0, 1), strict=True):       # steps 2, 7, then the flaw (0)
        np.testing.assert_array_equal(path.vertices[:len(polygons[i])], polygons[i][:, [0, 2]])
    assert hasattr(runs.crack_panel(plt.figure(), 2, polygons, steps, ("x", "y", "z"), (15, -60)), "zaxis")
    plt.close("all")


@pytest.mark.serial
def test_phase_profile_accounts_for_the_stepping(monkeypatch, tmp_path):
    """bench/profile_phases.py on the small demo (1 rank, 12 steps, past the switch to dissipation
    control): the phases are cumulative times of entry points that must not nest, so the remainder of
    the stepping ("stepper") is non-negative if and only if none is counted twice (1 ms: the timer's
    resolution over a few thousand calls), and the assembly and solve phases took time."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    bench = _bench_module("profile_phases")
    assert bench.main(["--case", "demo_notched_tension", "--steps", "12", "--ranks", "1", "--out",
                       str(tmp_path / "run"), "--results", str(tmp_path), "--docs", str(tmp_path), "--",
                       "--nodes", "5", "5", "9"]) == 0
    result = json.loads((tmp_path / "profile_phases.json").read_text())
    phases = result["slowest_rank"]["phases"]
    assert result["steps"] == 12 and "dissipation" in result["controls"]
    assert all(seconds >= -1e-3 for seconds in phases.values()), phases
    for name in ("tangent assembly", "residual assembly", "linear solves (bordered)", "output"):
        assert phases[name] > 0.0, name
    assert (tmp_path / "profile_phases.md").read_text().startswith("# Where the time")


@pytest.mark.serial
def test_crack_band_meshes_keep_their_scene(monkeypatch):
    """bench/crack_band_peaks.py compares peaks across meshes: each mesh must hold the same scene.
    Case 1: the flaws' four tips, y = L/2 ± (length − overlap)/2 ± length/2 (the ends of the two flaws
    as cases/two_horizontal_cracks.build places them), lie on node planes of every mesh (k / (ny − 1)
    for an integer k), and the crack planes, the mid-layers nearest to z = 0.45 and 0.55 m, are 0.1 m
    apart where nz − 1 is an odd multiple of 10 (the centre a node plane, the planes 1.5 layers off it)
    and 2 / 19 m on 19 layers (the centre a mid-layer, the planes the next ones). Hydraulic: the three
    fracture planes are y = 0.25, 0.75, 1.25 m on every mesh (mid-layers of an odd multiple of 3 layers
    over 1.5 m), and nx + ny is even (the case's half-turn symmetry). Tolerance 1e-12: sums of a few
    binary fractions, round-off only."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))      # its sibling modules
    monkeypatch.syspath_prepend(str(REPO))                # cases/
    bench = _bench_module("crack_band_peaks")
    from cases import hydraulic_fractures, two_horizontal_cracks

    d = bench.case1_geometry()
    half, shift = d.length / 2, (d.length - d.overlap) / 2
    tips = np.array([two_horizontal_cracks.L / 2 + sign * shift + end * half
                     for sign in (-1, 1) for end in (-1, 1)])
    distance = {11: 0.1, 20: 2 / 19, 31: 0.1}           # by nz
    for nodes in bench.CASE1_MESHES:
        layers = tips * (nodes[1] - 1)
        assert np.allclose(layers, np.round(layers), atol=1e-12, rtol=0), nodes
        assert bench.plane_distance(nodes) == pytest.approx(distance[nodes[2]], abs=1e-12), nodes
    h = hydraulic_fractures.parser().parse_args(bench.HYDRAULIC_SCENE)
    for nodes in bench.HYDRAULIC_MESHES:
        planes = hydraulic_fractures.fracture_planes(nodes, h.radius, h.spacing)
        assert planes == pytest.approx([0.25, 0.75, 1.25], abs=1e-12), nodes
        assert (nodes[0] + nodes[1]) % 2 == 0, nodes


def _hydraulic_run(directory: Path, walls: list[float], completed: bool = False) -> None:
    """A synthetic bench/hydraulic_paper.py run in `directory` (its kept history) and its results JSON
    beside it: step k at pressure k kPa, 0.1 k cm³, 903 + k cut cells, each outer fracture 0.07 m²."""
    directory.mkdir(parents=True)
    columns = ("step", "wall_s", "pressure", "volume_total", "cut_cells", "area_lower", "area_upper")
    lines = [",".join(columns)] + [f"{k},{w},{1e3 * k},{1e-7 * k},{903 + k},0.07,0.07"
                                   for k, w in enumerate(walls, start=1)]
    (directory / "history.csv").write_text("\n".join(lines) + "\n")
    (directory.parent / f"{directory.name}.json").write_text(json.dumps(
        {"steps": len(walls), "completed": completed, "wall_s": sum(walls), "pre_growth_s_per_step": 2.5}))


@pytest.mark.serial
def test_hydraulic_paper_times_the_papers_steps(monkeypatch, tmp_path):
    """bench/hydraulic_paper.py's comparison and summary.py's `hydraulic_paper_wall_s` on synthetic
    runs. Dissipation control: 160 steps whose walls cycle 2, 3, 1 s (step k: 1 + k mod 3), so its
    first 142 steps take 47 × 6 + 2 = 284 s and all 160 take 53 × 6 + 2 = 320 s; volume control:
    40 steps of 5 s. The summary takes dissipation control's first 142 steps, measured (not
    extrapolated); without that run, volume control's 40 steps give the lower bound 2.5 s (its mean
    pre-growth step) × 142 = 355 s. By 150 s of stepping dissipation control has done step 75 (25 × 6 =
    150 s: a step done at the checkpoint counts) and volume control step 30; each run's stop row is its
    last step. Exact: sums of small integers."""
    monkeypatch.syspath_prepend(str(REPO / "bench"))
    paper = _bench_module("hydraulic_paper")
    summary = _bench_module("summary")
    monkeypatch.setattr(paper, "RESULTS", tmp_path)
    monkeypatch.setattr(summary, "RESULTS", tmp_path)
    _hydraulic_run(tmp_path / "hydraulic_paper_dissipation", [1.0 + k % 3 for k in range(1, 161)])
    _hydraulic_run(tmp_path / "hydraulic_paper", [5.0] * 40)
    paper.compare(tmp_path)
    text = (tmp_path / "hydraulic_paper.md").read_text()
    assert "| 150 | dissipation | 75 |" in text and "| 150 | volume | 30 |" in text
    assert "| 320 (its stop) | dissipation | 160 |" in text and "| 200 (its stop) | volume | 40 |" in text
    assert "| 600 | volume | — (stopped before) |" in text
    assert "dissipation control: the paper's 142 steps in 284 s" in text
    assert "volume control: 40 of the paper's 142 steps in 200 s" in text
    known = summary.hydraulic_paper()
    assert known["wall_s"] == 284.0 and known["extrapolated"] is False
    assert "dissipation control" in known["basis"]
    (tmp_path / "hydraulic_paper_dissipation.json").unlink()
    known = summary.hydraulic_paper()
    assert known["wall_s"] == 2.5 * 142 and known["extrapolated"] is True
    assert "volume control" in known["basis"]
