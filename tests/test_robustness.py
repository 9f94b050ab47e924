"""Robustness: bad input fails fast (one line, exit code 2, nothing built, nothing lost), and extreme but
valid inputs still solve with the right physics (Poisson's ratio, load step, contact stiffness, full
damage, Weibull shape, a fully cut layer) — or stop with a report when the residual turns NaN.

The bad-input table runs the real command lines (serial only), batched in guard subprocesses: each
command ends with code 97 if a mesh is built or a form is compiled, so "fails before any mesh or form"
is checked, not assumed. Everything else runs in-process, serially and under mpirun -n 2.
"""

import json
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI

from cases import (
    demo_notched_tension,
    elliptical_crack,
    heterogeneous_cylinder,
    hydraulic_fractures,
    sneddon_penny,
    two_inclined_cracks,
)
from meshes.box import box_mesh, box_points_cells
from rockfrac_fx import compat
from rockfrac_fx.case import damage_law
from rockfrac_fx.cli import MAX_STEPS
from rockfrac_fx.epm.contact import ContactParameters, contact_tractions, gap
from rockfrac_fx.epm.flaws import disc, inclined_normal, rectangle
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.heterogeneity import weibull_field
from rockfrac_fx.loading import Displacement, Face, Fixed, Point
from rockfrac_fx.materials import vmib
from rockfrac_fx.materials.base import Material
from rockfrac_fx.materials.damage import Damage, DamageParameters
from rockfrac_fx.materials.elastic import Elastic, lame
from rockfrac_fx.mesh_check import check_mesh
from rockfrac_fx.scene import Scene
from rockfrac_fx.solver import SolverOptions
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.stepping import LoadStepper, StepperOptions
from rockfrac_fx.validate import (
    MODULUS_RANGE,
    STRESS_RANGE,
    ParameterError,
    check_restart_target,
    interval,
)

REPO = Path(__file__).resolve().parents[1]
E, NU = 30.5e9, 0.2
VMIB_PARAMS = vmib.VMIBParameters()
DAMAGE = DamageParameters()
# The case scripts' nominal increment: cases/demo_notched_tension.py runs --steps 40 by default.
DEFAULT_STEP = 1 / 40


# ------------------------------------------------------------------ bad input on the command line

POINT = ("-m", "rockfrac_fx.point")
SNEDDON = ("cases/sneddon_penny.py",)
RADIUS_RANGE, MAX_CELLS = sneddon_penny.RADIUS_RANGE, sneddon_penny.MAX_CELLS
DEMO = ("cases/demo_notched_tension.py",)

# id: (entry point, arguments, substrings the one-line message must hold: the parameter [and range])
BAD_INPUTS = {
    "point-vmib-nu-0.25": (POINT, ["--nu", "0.25"], ["nu = 0.25", "[0, 0.25)", "--allow-high-poisson"]),
    "point-E-zero": (POINT, ["--E", "0"], ["E = 0.0", "(0, inf)"]),
    "point-E-nan": (POINT, ["--E", "nan"], ["E = nan", "finite"]),
    "point-E-minus-inf": (POINT, ["--E", "-inf"], ["E = -inf", "(0, inf)"]),
    "point-eps-t-negative": (POINT, ["--eps-t", "-1e-4"], ["eps_t = -0.0001", "(0, inf)"]),
    "point-c-zero": (POINT, ["--c", "0"], ["c = 0.0", "(0, inf)"]),
    "point-n-inf": (POINT, ["--n", "inf"], ["n = inf", "[1, 50]"]),
    "point-steps-one": (POINT, ["--steps", "1"], ["steps = 1", "[2, "]),
    "point-max-strain-zero": (POINT, ["--max-strain", "0"], ["max-strain = 0.0", "non-zero"]),
    "point-rule-unshipped": (POINT, ["--rule", "lebedev-74"], ["rule='lebedev-74'", "allowed rule names"]),
    "point-model-unknown": (POINT, ["--model", "plastic"], ["model = 'plastic'", "vmib, damage"]),
    "point-damage-d-max-1": (POINT, ["--model", "damage", "--d-max", "1"], ["D_max = 1.0", "[0, 1)"]),
    "point-damage-phi-90": (POINT, ["--model", "damage", "--phi", "90"], ["phi = 90.0", "[0, 90)"]),
    "point-damage-unused-eps-c-nan": (POINT, ["--model", "damage", "--eps-c", "nan"], ["eps_c = nan"]),
    "point-eps-b-transition-wide": (POINT, ["--eps-b-transition", "1.5"],
                                    ["eps_b_transition = 1.5", "[0, 1]"]),
    "point-unknown-option": (POINT, ["--bogus", "1"], ["unrecognized arguments: --bogus"]),
    "point-abbreviated-option": (POINT, ["--max-str", "1e-4"], ["unrecognized arguments: --max-str"]),
    "sneddon-cells-one": (SNEDDON, ["--cells", "1"], ["cells = 1", "[2, 400]"]),
    "sneddon-pressure-nan": (SNEDDON, ["--pressure", "nan"], ["pressure = nan", interval(*STRESS_RANGE)]),
    "sneddon-radius-negative": (SNEDDON, ["--radius", "-1"], ["radius = -1.0", interval(*RADIUS_RANGE)]),
    "sneddon-nu-0.5": (SNEDDON, ["--nu", "0.5"], ["nu = 0.5", "[0, 0.5)"]),
    "sneddon-E-inf": (SNEDDON, ["--E", "inf"], ["E = inf", interval(*MODULUS_RANGE)]),
    # physically absurd but finite: refused by the physical ranges (validate.MODULUS_RANGE, STRESS_RANGE)
    # instead of ending in NaN or a solver failure (exit 3)
    "sneddon-E-huge": (SNEDDON, ["--E", "1e300"], ["E = 1e+300", interval(*MODULUS_RANGE), " Pa"]),
    "sneddon-E-tiny": (SNEDDON, ["--E", "1e-300"], ["E = 1e-300", interval(*MODULUS_RANGE)]),
    "sneddon-pressure-huge": (SNEDDON, ["--pressure", "1e300"],
                              ["pressure = 1e+300", interval(*STRESS_RANGE)]),
    "sneddon-radius-huge": (SNEDDON, ["--radius", "1e300"], ["radius = 1e+300", interval(*RADIUS_RANGE)]),
    "sneddon-cells-too-many": (SNEDDON, ["--cells", str(MAX_CELLS + 1)],
                               [f"cells = {MAX_CELLS + 1}", f"[2, {MAX_CELLS}]"]),
    "sneddon-steps-zero": (SNEDDON, ["--steps", "0"], ["steps = 0", "[1, "]),
    # an integer range prints as integers: MAX_STEPS = 10**6 as 1000000, not 1e+06
    "sneddon-steps-too-many": (SNEDDON, ["--steps", str(MAX_STEPS + 1)],
                               [f"steps = {MAX_STEPS + 1}", f"[1, {MAX_STEPS}]"]),
    # a checkpoint interval beyond the steps would never write one: [0, steps]
    "sneddon-checkpoint-every-beyond-steps": (SNEDDON, ["--steps", "2", "--checkpoint-every", "3"],
                                              ["checkpoint-every = 3", "[0, 2]"]),
    # a restart into a directory holding another run's history.csv and summary.json would truncate them
    "sneddon-restart-into-another-run": (SNEDDON, ["--restart", "{restart}", "--out", "{other}"],
                                         ["out = ", "another run's outputs", "history.csv, summary.json"]),
    "sneddon-min-step-zero": (SNEDDON, ["--min-step", "0"], ["min-step = 0.0", "(0, 1]"]),
    "sneddon-rtol-nan": (SNEDDON, ["--rtol", "nan"], ["rtol = nan", "[1e-14, 0.01]"]),
    "sneddon-linear-solver": (SNEDDON, ["--linear-solver", "superlu"],
                              ["linear-solver = 'superlu'", "lu, cg"]),
    "sneddon-line-search": (SNEDDON, ["--line-search", "trust"], ["line-search = 'trust'", "bt, cp"]),
    "sneddon-out-is-a-file": (SNEDDON, ["--out", "{file}"], ["out = ", "not a directory"]),
    "demo-nodes-two": (DEMO, ["--nodes", "2", "9", "17"], ["nodes (x) = 2", "[3, 400]"]),
    "demo-nodes-missing": (DEMO, ["--nodes", "9", "9"], ["argument --nodes", "3 arguments"]),
    "demo-notch-outside": (DEMO, ["--notch-depth", "0.2"], ["notch-depth = 0.2", "(0, 0.09]"]),
    "demo-max-strain-inf": (DEMO, ["--max-strain", "inf"], ["max-strain = inf", "(0, 50]"]),
    "demo-eps-b-transition-negative": (DEMO, ["--eps-b-transition", "-0.1"],
                                       ["eps_b_transition = -0.1", "[0, 1]"]),
    "demo-rule-odd-product": (DEMO, ["--rule", "product-3x5"],
                              ["rule='product-3x5'", "n_phi must be an even"]),
    "demo-max-newton-zero": (DEMO, ["--max-newton", "0"], ["max-newton = 0", "[1, 1000]"]),
    "demo-band-onset-below-the-peak": (DEMO, ["--fracture-energy", "100", "--band-onset", "0.5"],
                                       ["band-onset = 0.5", "[1, 16]"]),
    "point-band-onset-nan": (POINT, ["--fracture-energy", "100", "--element-size", "0.01",
                                     "--band-onset", "nan"], ["band-onset = nan", "finite"]),
    "demo-pc-lag-zero": (DEMO, ["--pc-lag", "0"], ["pc-lag = 0", "[1, 1000]"]),
    "demo-krylov-forcing-above-one": (DEMO, ["--krylov-forcing", "2"], ["krylov-forcing = 2", "[0, 1]"]),
    "demo-max-steps-zero": (DEMO, ["--max-steps", "0"], ["max-steps = 0", "[1, inf)"]),
    "demo-steps-not-int": (DEMO, ["--steps", "abc"], ["argument --steps", "'abc'"]),
    "demo-max-new-broken-negative": (DEMO, ["--max-new-broken", "-1"], ["max-new-broken = -1", "[0, inf)"]),
    "demo-checkpoint-every-beyond-steps": (DEMO, ["--steps", "5", "--checkpoint-every", "6"],
                                           ["checkpoint-every = 6", "[0, 5]"]),
}

# Runs entry points exactly as `python3 -m MODULE ARGS` / `python3 SCRIPT ARGS` would (runpy), many in one
# process (the Python and DOLFINx imports, ~1.5 s, once per batch instead of once per command line), after
# replacing mesh construction and the FFCx JIT with a guard that ends the command with code 97. Each
# command's file descriptors 1 and 2 go to its own files (C-level output included); its exit code is
# that of `sys.exit` (an uncaught exception: its traceback and 1, as the interpreter would). The plain
# command lines of `bad_runs` (separate interpreters, no guard) check that a batch changes nothing.
GUARD = """
import json, os, runpy, sys, tempfile, traceback
import dolfinx.cpp.mesh, dolfinx.jit, dolfinx.mesh
class Forbidden(BaseException):
    pass
def forbid(what):
    def stop(*args, **kwargs):
        raise Forbidden(what)
    return stop
dolfinx.mesh.create_mesh = dolfinx.cpp.mesh.create_mesh = forbid("a mesh was built")
dolfinx.jit.ffcx_jit = forbid("a form was compiled")
def exit_code(e):
    if e.code is None or isinstance(e.code, int):
        return e.code or 0
    print(e.code, file=sys.stderr)
    return 1
def run(kind, target, args):
    files = [tempfile.TemporaryFile() for _ in range(2)]
    saved, path0 = [os.dup(1), os.dup(2)], sys.path[0]
    for fd, f in zip((1, 2), files):
        os.dup2(f.fileno(), fd)
    sys.argv = [target, *args]
    try:
        if kind == "-m":
            runpy.run_module(target, run_name="__main__", alter_sys=True)
        else:
            sys.path[0] = os.path.dirname(os.path.abspath(target))
            runpy.run_path(target, run_name="__main__")
        code = 0
    except SystemExit as e:
        code = exit_code(e)
    except Forbidden as e:
        sys.stderr.write("GUARD: " + str(e) + " before the input was checked\\n")
        code = 97
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    sys.path[0] = path0
    for fd, old in zip((1, 2), saved):
        os.dup2(old, fd)
        os.close(old)
    texts = []
    for f in files:
        f.seek(0)
        texts.append(f.read().decode())
    return [code, *texts]
results, commands = sys.argv[1], json.loads(sys.argv[2])
with open(results, "w") as f:
    json.dump({key: run(*spec) for key, spec in commands.items()}, f)
"""


def guarded(entry: tuple, args: list[str]) -> tuple[str, str, list[str]]:
    """The (kind, target, arguments) of an entry point under the guard."""
    return ("-m", entry[1], args) if entry[0] == "-m" else ("path", entry[0], args)


def run(cmd: list[str], timeout: float = 120.0) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of a subprocess in the repository."""
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    return p.returncode, p.stdout, p.stderr


def run_guarded(commands: dict[str, tuple], plain: dict[str, list[str]] | None = None,
                batches: int = 2) -> dict[str, tuple[int, str, str]]:
    """Run the `guarded` commands in `batches` guard processes at once, and the `plain` command lines (a
    process each) beside them: (exit code, stdout, stderr) by key."""
    keys, plain = list(commands), plain or {}
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(max_workers=batches + len(plain)) as pool:
        jobs = []
        for i in range(batches):
            batch = json.dumps({key: commands[key] for key in keys[i::batches]})
            results = Path(tmp) / f"batch{i}.json"
            jobs.append((results, pool.submit(run, [sys.executable, "-c", GUARD, str(results), batch])))
        singles = {key: pool.submit(run, cmd) for key, cmd in plain.items()}
        runs = {}
        for results, job in jobs:
            code, out, err = job.result()
            assert code == 0 and out == "" and err == "", f"the guard batch failed ({code}):\n{out}{err}"
            runs |= {key: tuple(value) for key, value in json.loads(results.read_text()).items()}
        return runs | {key: job.result() for key, job in singles.items()}


def another_run(root: Path) -> tuple[Path, Path]:
    """(a run directory with a checkpoint, another run's output directory): what --restart needs to see
    (checkpoint/state.json) and the outputs a restart into the other directory would truncate."""
    source, other = root / "source", root / "other"
    (source / "checkpoint").mkdir(parents=True)
    (source / "checkpoint" / "state.json").write_text("{}\n")
    other.mkdir()
    (other / "history.csv").write_text("step,load\n1,0.5\n2,1.0\n")
    (other / "summary.json").write_text('{"completed": true, "parameters": {"restart": null}}\n')
    return source, other


@pytest.fixture(scope="module")
def bad_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("robustness")
    a_file = root / "a_file.txt"
    a_file.write_text("not a directory\n")
    source, other = another_run(root / "runs")
    commands = {key: guarded(entry, [a.format(file=a_file, restart=source, other=other) for a in args])
                for key, (entry, args, _) in BAD_INPUTS.items()}
    # the guard does fire once a mesh is built (valid input, never reaching the solve)
    commands["guard-fires"] = guarded(SNEDDON, ["--cells", "2", "--out", str(a_file.parent / "guarded")])
    # the same bad inputs without the guard, each in its own interpreter: the plain command lines users type
    plain = {"plain:" + key: [sys.executable, *BAD_INPUTS[key][0], *BAD_INPUTS[key][1]]
             for key in PLAIN}
    return run_guarded(commands, plain)


PLAIN = ("point-vmib-nu-0.25", "sneddon-cells-one", "demo-notch-outside")


@pytest.mark.serial
@pytest.mark.parametrize("key", list(BAD_INPUTS))
def test_bad_input_is_one_line_and_exit_2(bad_runs, key):
    """Exit code 2 (not 97: nothing was built or compiled first), one line on stderr that names the
    parameter (and its allowed range where it has one), no traceback, nothing on stdout."""
    code, out, err = bad_runs[key]
    lines = err.strip().splitlines()
    assert code == 2, f"exit code {code}:\n{err}"
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for expected in BAD_INPUTS[key][2]:
        assert expected in lines[0], f"{expected!r} not in {lines[0]!r}"
    assert out == ""


@pytest.mark.serial
def test_negative_numbers_in_any_notation_are_values():
    """`--max-strain -1e-4` (compression) is a value: plain argparse would take "-1e-4" for an option."""
    from rockfrac_fx.point import parser

    for text in ("-1e-4", "-2.5E-4", "-.0003", "-3", "-inf"):
        assert parser().parse_args(["--max-strain", text]).max_strain == float(text)


@pytest.mark.serial
def test_plain_command_lines_and_guard(bad_runs):
    """The plain command lines behave exactly as the guarded ones (the guard changes nothing before a
    mesh exists), and the guard does catch a mesh being built (valid input: exit 97)."""
    for key in PLAIN:
        assert bad_runs["plain:" + key] == bad_runs[key]
    code, _, err = bad_runs["guard-fires"]
    assert code == 97 and "GUARD: a mesh was built" in err, err


@pytest.mark.serial
def test_bad_input_leaves_existing_results_alone(tmp_path):
    """An output directory that already holds a run's results: bad-input runs of both cases pointed at
    it change nothing in it (same files, same bytes, same modification times)."""
    out = tmp_path / "results"
    (out / "displacement.bp").mkdir(parents=True)
    files = {"history.csv": "step,load\n1,0.5\n", "summary.json": '{"completed": true}\n',
             "displacement.bp/data.0": "x" * 100}
    for name, text in files.items():
        (out / name).write_text(text)
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()}
    runs = run_guarded({
        "sneddon": guarded(SNEDDON, ["--out", str(out), "--pressure", "-1"]),
        "demo": guarded(DEMO, ["--out", str(out), "--steps", "0"]),
    })
    for key, (code, _, err) in runs.items():
        assert code == 2, f"{key}: {err}"
    after = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in out.iterdir()) == ["displacement.bp", "history.csv", "summary.json"]


@pytest.mark.serial
@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_bad_input_under_mpirun_prints_once():
    """mpirun -n 2: every rank exits 2 (mpirun reports 2), the message appears once (rank 0 only)."""
    # this pytest process may be an MPI singleton: do not hand its PMIx identity to the new job
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMIX_", "OMPI_COMM_WORLD"))}
    cmd = ["mpirun", "-n", "2", sys.executable, "-m", "rockfrac_fx.point", "--nu", "0.3"]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 2, p.stderr
    messages = [line for line in p.stderr.splitlines() if line.startswith("error:")]
    assert len(messages) == 1 and "nu = 0.3" in messages[0], p.stderr
    assert "Traceback" not in p.stderr


def test_restart_into_another_runs_outputs_is_refused(tmp_path):
    """--restart DIR --out OTHER resumes by truncating OTHER/history.csv to the checkpoint's step and
    appending (rockfrac_fx.output.RunOutput): when OTHER holds another run's outputs they would be lost,
    so the command line is refused naming --out, before anything is built, and OTHER keeps its bytes.
    Allowed (nothing of another run is lost): DIR itself (under any spelling), a new or an empty
    directory, one without history.csv and summary.json, and an earlier restart from DIR (its
    summary.json names DIR as its restart)."""
    source, other = another_run(tmp_path)
    before = {p.name: p.read_bytes() for p in other.iterdir()}
    refused = r"out = .*another run's outputs \(history\.csv, summary\.json\)"
    with pytest.raises(ParameterError, match=refused):
        sneddon_penny.main(["--restart", str(source), "--out", str(other)])
    assert {p.name: p.read_bytes() for p in other.iterdir()} == before
    (other / "summary.json").unlink()
    with pytest.raises(ParameterError, match=r"another run's outputs \(history\.csv\)"):
        check_restart_target("out", str(other), str(source))      # no summary: nothing says whose it is
    for allowed in (source, source / ".", tmp_path / "new", tmp_path / "notes"):
        if allowed.name == "notes":
            allowed.mkdir()
            (allowed / "README.txt").write_text("not a run\n")
        check_restart_target("out", str(allowed), str(source))
    earlier = tmp_path / "earlier_restart"
    earlier.mkdir()
    (earlier / "history.csv").write_text("step,load\n")
    (earlier / "summary.json").write_text(json.dumps({"parameters": {"restart": str(source / ".")}}))
    check_restart_target("out", str(earlier), str(source))
    (earlier / "summary.json").write_text(json.dumps({"parameters": {"restart": str(other)}}))
    with pytest.raises(ParameterError, match="out = "):
        check_restart_target("out", str(earlier), str(source))


def _help(main_or_parser) -> str:
    """The --help text of a parser or of a main(argv) that builds its parser, whitespace collapsed
    (argparse wraps lines)."""
    if callable(getattr(main_or_parser, "format_help", None)):
        return " ".join(main_or_parser.format_help().split())
    import contextlib
    import io

    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as stop:
        main_or_parser(["--help"])
    assert stop.value.code == 0
    return " ".join(out.getvalue().split())


def test_max_steps_stops_a_run_that_then_resumes(shared_tmp):
    """--max-steps 2 stops the demo after two steps with exit 0 and a summary that says so (not
    completed, end "max-steps"); its checkpoint resumes it, and the resumed run's bound counts its own
    steps (the history goes on from step 3)."""
    out = Path(shared_tmp) / "demo"
    argv = ["--nodes", "5", "5", "9", "--steps", "10", "--checkpoint-every", "2", "--out", str(out)]
    assert demo_notched_tension.main([*argv, "--max-steps", "2"]) == 0
    MPI.COMM_WORLD.barrier()
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["steps"], summary["completed"], summary["end"]) == (2, False, "max-steps")
    assert demo_notched_tension.main([*argv, "--max-steps", "1", "--restart", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["steps"], summary["end"]) == (3, "max-steps")
    assert (out / "history.csv").read_text().count("\n") == 1 + 3


def test_help_shows_the_allowed_ranges():
    """Every option whose value is checked prints the range its check allows (the same constants), an
    integer range as integers (MAX_STEPS as 1000000, not 1e+06), and sneddon's help shows the defaults
    like the other cases."""
    demo = _help(demo_notched_tension.main)
    assert f"in (0, {demo_notched_tension.MAX_NOTCH:g}]" in demo
    assert f"in (0, {demo_notched_tension.MAX_STRAIN:g}]" in demo
    assert f"in [1, {MAX_STEPS}]" in demo and "1e+06" not in demo
    inclined = _help(two_inclined_cracks.parser())
    assert f"in (0, {two_inclined_cracks.MAX_FLAW_LENGTH:g}]" in inclined
    assert f"[{-two_inclined_cracks.MAX_BRIDGE:g}, {two_inclined_cracks.MAX_BRIDGE:g}]" in inclined
    ellipse = _help(elliptical_crack.parser())
    assert ellipse.count(f"in (0, {elliptical_crack.MAX_SEMI_AXIS:g}]") == 2        # --a and --b
    sneddon = _help(sneddon_penny.main)
    for text in (f"in [2, {MAX_CELLS}]", f"in {interval(*MODULUS_RANGE)}", "in [0, 0.5)",
                 f"in {interval(*STRESS_RANGE)}", f"in {interval(*RADIUS_RANGE)}", "(default: 12)",
                 "(default: 30500000000.0)"):
        assert text in sneddon, text
    cylinder = _help(heterogeneous_cylinder.parser())
    assert f"in {interval(*MODULUS_RANGE)}" in cylinder and f"in {interval(*STRESS_RANGE)}" in cylinder


def test_weibull_none_is_homogeneous(comm):
    """`--weibull-E none --weibull-strength none` switches the cylinder's Weibull fields off (its help
    says so): the parsed shapes are None and the damage parameters are the uniform numbers of the
    options (no DG0 field); the defaults stay the paper's shapes 5 and 4, and any other value is checked
    against [1, 1e4]."""
    p = heterogeneous_cylinder.parser()
    args = p.parse_args(["--weibull-E", "none", "--weibull-strength", "None"])
    assert (args.weibull_E, args.weibull_strength) == (None, None)
    law = damage_law(box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3)), args, E=args.E, sigma_c=args.sigma_c)
    params = law.params
    assert isinstance(params.E, float) and params.E == args.E
    assert isinstance(params.sigma_c, float) and params.sigma_c == args.sigma_c
    defaults = heterogeneous_cylinder.parser().parse_args([])
    assert (defaults.weibull_E, defaults.weibull_strength) == (5.0, 4.0)
    with pytest.raises(ParameterError, match=r"weibull-E = 0\.5: .*\[1, 10000\], or none"):
        heterogeneous_cylinder.parser().parse_args(["--weibull-E", "0.5"])


def test_hydraulic_step_defaults_when_unset():
    """--pressure-step, --volume-step and --end-force default to None so that giving one the control does
    not use is refused; unset, both steps take the values they had (75 kPa, 2e-7 m³) under every
    control, and --end-force stays unset but under dissipation control: the summary's parameters, which
    a restart compares, stay those of earlier runs."""
    import argparse

    for control in hydraulic_fractures.CONTROLS:
        args = argparse.Namespace(control=control, pressure_step=None, volume_step=None, end_force=None,
                                  steps=10)
        hydraulic_fractures.check_control(args)
        assert (args.pressure_step, args.volume_step) == (75e3, 2e-7)
        assert args.end_force == (0.01 if control == "dissipation" else None)


@pytest.mark.parametrize("module", [two_inclined_cracks, elliptical_crack])
def test_compression_cases_record_the_built_flaw_size(monkeypatch, tmp_path, module):
    """The flaws are built with their half lengths adjusted off the section centroids (by less than
    h/(4a): cube_compression.clear_of_sections), so summary.json's parameters carry the built half
    lengths besides the requested ones. On 8³ nodes the two-flaw case builds a = 0.0821 for the requested
    0.1. The scene and the run are replaced by stand-ins: only what main() hands to run_case is read."""
    captured = {}

    def scene(args, flaws, name, comm=None):
        return SimpleNamespace(epm=SimpleNamespace(flaws=flaws))

    def run(scene, args, **kwargs):
        captured.update(kwargs["parameters"])
        return 0

    monkeypatch.setattr(module, "compression_scene", scene)
    monkeypatch.setattr(module, "run_case", run)
    nodes = (8, 8, 8)
    assert module.main(["--nodes", *map(str, nodes), "--out", str(tmp_path / "out")]) == 0
    h = 1.0 / (nodes[0] - 1)
    if module is two_inclined_cracks:
        flaws = module.inclined_flaws(nodes, 0.2, 45.0, (0.0, 0.2))
        requested = 0.1
    else:
        flaws = [module.inclined_ellipse(nodes, 0.2, 0.15, 45.0)]
        requested = 0.2
    assert captured["built_half_lengths"] == {f.name: list(f.half_lengths) for f in flaws}
    built = flaws[-1].half_lengths[0]
    assert built != requested and abs(built / requested - 1) <= h / (4 * requested) + 1e-12
    if module is two_inclined_cracks:
        assert captured["built_flaw_length"] == 2 * built


# ------------------------------------------------------------------ meshes


def mesh_from(comm, points, cells):
    """A mesh of the given global arrays (given on rank 0, distributed)."""
    if comm.rank != 0:
        points, cells = np.empty((0, 3)), np.empty((0, 4), dtype=np.int64)
    return compat.create_mesh(comm, cells, points)


def test_check_mesh(comm):
    """box_mesh passes, and so does the same mesh with every cell's handedness reversed (consistently
    oriented). Pushing the centre node of a 3×3×3-node box past the x = 1 face inverts 4 cells, and a
    flat cell (four coplanar nodes) is degenerate: both raise a ParameterError naming the mesh."""
    points, cells = box_points_cells((1, 1, 1), (3, 3, 3))
    assert check_mesh(mesh_from(comm, points, cells)) is not None
    check_mesh(mesh_from(comm, points, cells[:, [0, 1, 3, 2]]))
    moved = points.copy()
    moved[13] += (0.6, 0.0, 0.0)        # node (1, 1, 1), the centre (0.5, 0.5, 0.5)
    with pytest.raises(ParameterError, match=r"mesh: 4 degenerate or inverted .* is inverted"):
        check_mesh(mesh_from(comm, moved, cells))
    flat = np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 0)], dtype=float)
    with pytest.raises(ParameterError, match=r"mesh: 1 degenerate .* is degenerate: oriented volume 0"):
        check_mesh(mesh_from(comm, flat, np.array([[0, 1, 2, 3], [1, 4, 2, 0]])))


# ------------------------------------------------------------------ extremes that must solve


def rollers():
    """Uniaxial stress: each of three faces held in its normal direction only."""
    return [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]


def lateral_rollers():
    """Uniaxial strain: all four sides and the bottom on rollers (P1 is exact for layered media)."""
    return [Fixed(Face("xmin"), (0,)), Fixed(Face("xmax"), (0,)), Fixed(Face("ymin"), (1,)),
            Fixed(Face("ymax"), (1,)), Fixed(Face("zmin"), (2,))]


def constrained_modulus(E, nu):
    lmbda, mu = lame(E, nu)
    return lmbda + 2 * mu


def mean_lateral_strain(scene) -> float:
    """∫ ε_xx dx (volume 1 boxes: the mean lateral strain)."""
    return compat.assemble_scalar(compat.form(scene.eps[0, 0] * scene.dx), scene.domain.comm)


def assert_finite(comm, u):
    assert comm.allreduce(bool(np.isfinite(u.x.array).all()), op=MPI.LAND)


@pytest.mark.parametrize("nu", [0.0, 0.249, pytest.param(0.2499, marks=pytest.mark.stress)])
def test_vmib_poisson_ratio_extremes(comm, nu):
    """VMIB at ν = 0 and 0.249 (just below the 0.25 limit, r → 0), uniaxial stress at ε = 1e-3 ε_t: the
    reaction is E·A·ε and the lateral strain −ν ε. Tolerance 1e-10 relative: at κ = 1e-3 the bond law
    f = exp(−c κ⁴) departs from 1 by c·1e-12 = 1.5e-13 (measured 6e-14 and 1.2e-13), and the
    Lebedev-14 rule (degree 5 ≥ 4) makes the linear limit exactly isotropic."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = vmib.VMIB(vmib.VMIBParameters(nu=nu), get_rule("lebedev-14"))
    strain = 1e-3 * VMIB_PARAMS.eps_t
    scene = Scene(domain, law, rollers(), [Displacement(Face("zmax"), 2, strain)], name="vmib_nu")
    scene.set_load(1.0)
    result = scene.solver.solve()
    assert result.converged, result.reason_name
    assert scene.reactions()[0] == pytest.approx(E * strain, rel=1e-10)
    assert mean_lateral_strain(scene) == pytest.approx(-nu * strain, rel=1e-10, abs=1e-10 * strain)


@pytest.mark.parametrize("nu", [0.0, 0.499, pytest.param(0.4999, marks=pytest.mark.stress)])
def test_elastic_poisson_ratio_extremes(comm, nu):
    """Elasticity at ν = 0 and 0.499 (nearly incompressible, λ = 250 E: P1 locks in general, but the
    homogeneous uniaxial stress state on rollers is in the P1 space, so it is reproduced exactly).
    Reaction E·A·ε and lateral strain −ν ε to 1e-9: LU round-off grows with λ/μ ≈ 500 (measured 1e-15)."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    strain = 1e-4
    scene = Scene(domain, Elastic(E, nu), rollers(), [Displacement(Face("zmax"), 2, strain)], name="nu")
    scene.set_load(1.0)
    result = scene.solver.solve()
    assert result.converged, result.reason_name
    assert scene.reactions()[0] == pytest.approx(E * strain, rel=1e-9)
    assert mean_lateral_strain(scene) == pytest.approx(-nu * strain, rel=1e-9, abs=1e-9 * strain)


@pytest.mark.parametrize("scale", [1e-6, pytest.param(1e-10, marks=pytest.mark.stress)])
def test_tiny_load_step_solves(comm, scale):
    """VMIB bar, three steps of 1e-6 × the default increment (load fraction 2.5e-8 each, strain ~1e-8
    ε_t; the stress tier: 1e-10 ×): each Newton solve converges without cut-back although the forces are
    1e-7 (1e-11) of the usual ones (the absolute tolerance follows the problem's force scale), and the
    reaction is E·A·ε to 1e-9 (the bond law is linear to 1e-30 there; 1e-9 is the Newton tolerance).
    Without the predictor, so that every step's Newton runs (`test_predictor_is_exact_on_a_linear_path`:
    with it, steps after the first start at the solution)."""
    step = scale * DEFAULT_STEP
    domain = box_mesh(comm, (0.5, 0.5, 1.0), (2, 2, 6))
    law = vmib.VMIB(VMIB_PARAMS, get_rule("lebedev-14"))
    total = 3 * VMIB_PARAMS.eps_t
    scene = Scene(domain, law, rollers(), [Displacement(Face("zmax"), 2, total)], name="vmib_tiny")
    reactions = []
    options = StepperOptions(initial_step=step, max_step=step, min_step=step / 64, predictor=False)
    report = LoadStepper(scene, options,
                         on_step=lambda r: reactions.append((r, scene.reactions()[0]))).run(max_steps=3)
    assert [r.step for r, _ in reactions] == [1, 2, 3] and not report.failure
    for record, reaction in reactions:
        assert record.cutbacks == 0 and record.newton_iterations >= 1
        assert reaction == pytest.approx(E * 0.25 * record.fraction * total, rel=1e-9)


def test_predictor_is_exact_on_a_linear_path(comm):
    """The VMIB bar at strains of ~1e-8 ε_t, where the bond law is linear to 1e-30: the displacement
    extrapolated along the last load step is the next step's solution, so with the predictor every step
    after the first converges at its initial residual (0 Newton iterations; the first has no last step
    and needs ≥ 1), and the reactions are E·A·ε to 1e-9 (the Newton tolerance), as without it."""
    step = 1e-6 * DEFAULT_STEP
    domain = box_mesh(comm, (0.5, 0.5, 1.0), (2, 2, 6))
    total = 3 * VMIB_PARAMS.eps_t
    scene = Scene(domain, vmib.VMIB(VMIB_PARAMS, get_rule("lebedev-14")), rollers(),
                  [Displacement(Face("zmax"), 2, total)], name="vmib_predicted")
    reactions = []
    report = LoadStepper(scene, StepperOptions(initial_step=step, max_step=step, min_step=step / 64),
                         on_step=lambda r: reactions.append((r, scene.reactions()[0]))).run(max_steps=4)
    assert not report.failure and [r.newton_iterations for r, _ in reactions][0] >= 1
    assert [r.newton_iterations for r, _ in reactions][1:] == [0, 0, 0]
    for record, reaction in reactions:
        assert reaction == pytest.approx(E * 0.25 * record.fraction * total, rel=1e-9)


def weak_layer_damage_scene(comm, max_new_damaged):
    """A 1 m bar (2×2×6 nodes, 5 layers of 0.2 m) in uniaxial strain, σ_t 15 % lower in the middle layer,
    pulled to a mean strain 3 σ_t/E. The weak layer fails, takes D = D_max and the rest unloads."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (2, 2, 6))
    layer = np.abs(compat.cell_vertex_coordinates(domain).mean(axis=1)[:, 2] - 0.5) < 0.1
    sigma_t = fem.Function(compat.dg0_space(domain), name="sigma_t")
    cells = compat.cell_dofs(sigma_t.function_space)[0][:, 0]
    sigma_t.x.array[cells] = np.where(layer, 0.85, 1.0) * DAMAGE.sigma_t
    law = Damage(DamageParameters(sigma_t=sigma_t), max_new_damaged=max_new_damaged)
    total = 3 * DAMAGE.sigma_t / DAMAGE.E
    scene = Scene(domain, law, lateral_rollers(), [Displacement(Face("zmax"), 2, total)],
                  solver_options=SolverOptions(atol=1e-12 * DAMAGE.sigma_c), name="weak_layer")
    return scene, law, layer, total


@pytest.mark.parametrize("factor", [1, 20, pytest.param(40, marks=pytest.mark.stress)])
def test_load_step_20_times_the_default_cuts_back(comm, factor):
    """The weak-layer damage bar with steps of 1× and 20× the default increment, and at most the weak
    layer's cell count newly damaged per step. The 20× step (half the load) would damage every cell at
    once: the stepper cuts back (> 0 cut-backs) until only the weak layer fails, and completes. Both
    end in the same state: D = D_max in the weak layer, 0 elsewhere, and the reaction of springs in
    series, A·d / ((L − t)/M + t/((1 − D_max) M)) with M the constrained modulus, to 1e-9 (P1 is exact
    for layered uniaxial strain; measured 4e-15)."""
    scene, law, layer, total = weak_layer_damage_scene(comm, max_new_damaged=5)   # 1 hexahedron per layer
    step = factor * DEFAULT_STEP
    report = LoadStepper(scene,
                         StepperOptions(initial_step=step, max_step=step, min_step=step / 64)).run()
    assert report.completed, report.failure
    cutbacks = sum(r.cutbacks for r in report.records)
    if factor > 1:
        assert cutbacks > 0
    else:
        assert cutbacks == 0
    n = compat.owned_cells(scene.domain)
    D = law.D.x.array[compat.cell_dofs(law.D.function_space)[0][:, 0]][:n]
    np.testing.assert_array_equal(D, np.where(layer[:n], DAMAGE.D_max, 0.0))
    M = constrained_modulus(DAMAGE.E, DAMAGE.nu)
    series = total / (0.8 / M + 0.2 / ((1 - DAMAGE.D_max) * M))
    assert scene.reactions()[0] == pytest.approx(series, rel=1e-9)
    assert_finite(comm, scene.u)


def through_cut_scene(comm, sign, K_n_factor=1.0):
    """Unit cube in uniaxial strain (3×3×6 nodes), pushed (sign −1) or pulled (+1) by 1e-4 along z, cut
    across its whole section by a flaw at z = 0.5: every cell of the layer 0.4 < z < 0.6 is cut."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 6))
    contact = ContactParameters(K_n=K_n_factor * ContactParameters().K_n)
    flaw = rectangle((0.5, 0.5, 0.5), (0, 0, 1), (1, 0, 0), 0.6, 0.6, name="through")
    epm = ElementPartition(domain, contact, flaws=[flaw], grow=False)
    scene = Scene(domain, Elastic(E, NU), lateral_rollers(), [Displacement(Face("zmax"), 2, sign * 1e-4)],
                  epm=epm, name="through_cut")
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.5, max_step=0.5)).run()
    assert report.completed, report.failure
    layer_cells = 2 * 2 * 5
    assert epm.cells.count() == layer_cells and epm.cells.area() == pytest.approx(1.0, rel=1e-12)
    assert_finite(comm, scene.u)
    return scene, epm, contact


def crack_plane_forces(scene, epm) -> tuple[float, float]:
    """(contact force, residual-bulk force) across the crack: the virtual work of each term on the field
    w = e_z above the layer, 0 below, linear across it. Their sum is the reaction (equilibrium of the
    part above the crack), for any contact stiffness."""
    w = fem.Function(scene.space)
    w.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], np.clip((x[2] - 0.4) / 0.2, 0.0, 1.0)]))
    t_n, _ = contact_tractions(scene.u, epm.cells, epm.K_n, epm.K_s, epm.h)
    contact = compat.assemble_scalar(compat.form(epm.cells.weight * t_n * scene.dx), scene.domain.comm)
    bulk_form = ufl.inner(epm.bulk_factor() * scene.material.stress, ufl.sym(ufl.grad(w))) * scene.dx
    return contact, compat.assemble_scalar(compat.form(bulk_form), scene.domain.comm)


@pytest.mark.parametrize("K_n_factor", [1e-3, 1.0, 1e3, pytest.param(1e5, marks=pytest.mark.stress)])
def test_contact_stiffness_extremes(comm, K_n_factor):
    """K_n from 1e-3 to 1e3 × Table 1's 1 GPa (the stress tier: 1e5 ×) on the fully cut layer under
    compression. Equilibrium of the part above the crack: reaction = −contact force + residual-bulk
    force, to 1e-8 of the reaction (the Newton tolerance; the identity is exact), with the residual bulk
    (1e-6) carrying < 1e-3 of it.
    The uniform uniaxial-strain field with the layer as a spring K_n/h in series is admissible, so it
    bounds |R| from above (minimum potential energy); the contact's lumping on node groups lets the
    layer distort, measured 0.3–8.5 % below the bound, asserted within 15 %."""
    scene, epm, contact = through_cut_scene(comm, -1, K_n_factor)
    (reaction,) = scene.reactions()
    force, bulk = crack_plane_forces(scene, epm)
    assert reaction < 0 and force > 0
    assert reaction == pytest.approx(-force + bulk, rel=1e-8)
    assert abs(bulk) < 1e-3 * abs(reaction)
    M = constrained_modulus(E, NU)
    k_layer = contact.K_n / contact.h + contact.residual_bulk * M / 0.2
    bound = 1e-4 / (0.8 / M + 1 / k_layer)
    assert 0.85 * bound <= abs(reaction) <= bound * (1 + 1e-9)


def test_fully_cut_layer_in_tension_is_the_residual_bulk(comm):
    """The same fully cut layer in tension: the crack opens, no contact force, and the layer keeps only
    its residual bulk stiffness 1e-6 M: the reaction is that of springs in series, exactly (uniaxial
    strain, layered: P1 exact; 1e-8 for the 1e6 stiffness contrast, measured 2e-10)."""
    scene, epm, contact = through_cut_scene(comm, +1)
    (reaction,) = scene.reactions()
    force, bulk = crack_plane_forces(scene, epm)
    assert force == 0.0
    M = constrained_modulus(E, NU)
    expected = 1e-4 / (0.8 / M + 0.2 / (contact.residual_bulk * M))
    assert reaction == pytest.approx(expected, rel=1e-8)
    assert reaction == pytest.approx(bulk, rel=1e-8)
    _, g, _ = gap(scene.u, epm.cells)
    opening = compat.assemble_scalar(compat.form(epm.cells.weight * g * scene.dx), comm)
    assert opening == pytest.approx(1e-4 - 0.8 * reaction / M, rel=1e-8)


def test_zero_shear_stiffness_inclined_flaw_solves(comm):
    """K_s = 0 exactly and no friction: an embedded penny crack inclined 30° under uniaxial compression
    (9³ nodes, bottom on rollers, two pinned nodes against rigid motion, LU) still solves — the crack
    faces slide freely, the surrounding rock holds them. No shear traction is transmitted (exactly 0),
    the closed crack carries compression, the mean slip is within a factor 2 of the closed form
    (2/3)·8(1−ν)aτ/(π(2−ν)G) (a 2-cells-per-radius staircase; measured 0.73), and the cube is softened
    by the crack but by less than 10 % (measured 1.1 %)."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (9, 9, 9))
    flaw = disc((0.5, 0.5, 0.5), inclined_normal(30.0), 0.25, name="penny")
    epm = ElementPartition(domain, ContactParameters(K_s=0.0), flaws=[flaw], grow=False)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Point((0.0, 0.0, 0.0)), (0, 1)),
             Fixed(Point((1.0, 0.0, 0.0)), (1,))]
    scene = Scene(domain, Elastic(E, NU), fixed, [Displacement(Face("zmax"), 2, -1e-4)], epm=epm,
                  solver_options=SolverOptions(linear_solver="lu"), name="ks0")
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.5, max_step=0.5)).run()
    assert report.completed, report.failure
    assert_finite(comm, scene.u)
    t_n, t_t = contact_tractions(scene.u, epm.cells, epm.K_n, epm.K_s, epm.h)
    shear = compat.assemble_scalar(compat.form(epm.cells.weight * ufl.dot(t_t, t_t) * scene.dx), comm)
    normal = compat.assemble_scalar(compat.form(epm.cells.weight * t_n * scene.dx), comm)
    assert shear == 0.0 and normal > 0
    _, _, w_t = gap(scene.u, epm.cells)
    slip_form = compat.form(epm.cells.weight * ufl.sqrt(ufl.dot(w_t, w_t)) * scene.dx)
    slip = compat.assemble_scalar(slip_form, comm)
    force = -scene.reactions()[0]
    tau = force * np.sin(np.radians(30.0)) * np.cos(np.radians(30.0))
    G = E / (2 * (1 + NU))
    mean_slip = (2 / 3) * 8 * (1 - NU) * 0.25 * tau / (np.pi * (2 - NU) * G)
    assert 0.5 * mean_slip <= slip / epm.cells.area() <= 2.0 * mean_slip
    assert 0.9 * E * 1e-4 <= force < E * 1e-4


def test_full_damage_layer_is_springs_in_series(comm):
    """D = D_max in the whole middle layer (set directly, below every onset elsewhere: mean strain
    0.5 σ_t/E): Newton converges and the reaction is the closed form of springs in series,
    A·d / ((L − t)/M + t/((1 − D_max) M)), in uniaxial strain: exact for P1, 1e-10 (measured 8e-16).
    D stays D_max in the layer and 0 elsewhere."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 6))
    law = Damage(DAMAGE)
    total = 0.5 * DAMAGE.sigma_t / DAMAGE.E
    scene = Scene(domain, law, lateral_rollers(), [Displacement(Face("zmax"), 2, total)],
                  solver_options=SolverOptions(atol=1e-12 * DAMAGE.sigma_c), name="dmax_layer")
    layer = np.abs(compat.cell_vertex_coordinates(domain).mean(axis=1)[:, 2] - 0.5) < 0.1
    dofs = compat.cell_dofs(law.D.function_space)[0][:, 0]
    law.D.x.array[dofs[layer]] = DAMAGE.D_max
    law.D.x.scatter_forward()
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.5, max_step=0.5)).run()
    assert report.completed, report.failure
    M = constrained_modulus(DAMAGE.E, DAMAGE.nu)
    series = total / (0.8 / M + 0.2 / ((1 - DAMAGE.D_max) * M))
    assert scene.reactions()[0] == pytest.approx(series, rel=1e-10)
    n = compat.owned_cells(domain)
    np.testing.assert_array_equal(law.D.x.array[dofs][:n], np.where(layer[:n], DAMAGE.D_max, 0.0))


@pytest.mark.parametrize("shape", [pytest.param(0.5, marks=pytest.mark.stress), 1.0, 50.0,
                                   pytest.param(200.0, marks=pytest.mark.stress)])
def test_weibull_shape_extremes_solve(comm, shape):
    """Weibull shape 1 (exponential: E spans 3 orders of magnitude here) and 50 (nearly uniform) for both
    E and σ_t of the damage law, a 4×4×4-node box in uniaxial strain pulled to 2 σ_t/E: completes, cells
    damage, no NaN. Physics: after one more solve with the committed D (so reaction and D belong
    together), the reaction lies between the Reuss and Voigt means of the cells' moduli (1 − D) M_i
    (the uniform strain is admissible in P1: Voigt bounds the discrete energy from above; the discrete
    solution is stiffer than the exact one, which Reuss bounds from below), with 1e-9 for round-off."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (4, 4, 4))
    E_field = weibull_field(domain, DAMAGE.E, shape, seed=3, name="E")
    sigma_t = weibull_field(domain, DAMAGE.sigma_t, shape, seed=4, name="sigma_t")
    law = Damage(DamageParameters(E=E_field, sigma_t=sigma_t))
    total = 2 * DAMAGE.sigma_t / DAMAGE.E
    scene = Scene(domain, law, lateral_rollers(), [Displacement(Face("zmax"), 2, total)],
                  solver_options=SolverOptions(atol=1e-12 * DAMAGE.sigma_c), name="weibull")
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.25, max_step=0.25)).run()
    assert report.completed, report.failure
    assert scene.solver.solve().converged
    assert_finite(comm, scene.u)
    n = compat.owned_cells(domain)
    cell = compat.cell_dofs(law.D.function_space)[0][:n, 0]
    D, E_cells = law.D.x.array[cell], E_field.x.array[compat.cell_dofs(E_field.function_space)[0][:n, 0]]
    volume = np.abs(np.linalg.det(np.diff(compat.cell_vertex_coordinates(domain)[:n], axis=1))) / 6
    modulus = (1 - D) * constrained_modulus(E_cells, DAMAGE.nu)
    voigt = comm.allreduce(float(modulus @ volume))
    reuss = 1 / comm.allreduce(float((volume / modulus).sum()))
    effective = scene.reactions()[0] / total
    assert reuss * (1 - 1e-9) <= effective <= voigt * (1 + 1e-9)
    assert comm.allreduce(int(np.count_nonzero(D))) > 0


class SqrtLaw:
    """σ = C:ε · sqrt(1 − tr ε / ε0): NaN once tr ε > ε0 (sqrt of a negative number)."""

    name = "sqrt"

    def __init__(self, eps0: float):
        self.eps0 = eps0

    def build(self, domain, eps, cut_mask=None):
        lmbda, mu = lame(E, NU)
        sigma = (lmbda * ufl.tr(eps) * ufl.Identity(3) + 2 * mu * eps) * ufl.sqrt(1 - ufl.tr(eps) / self.eps0)
        return Material(sigma)


def test_nan_residual_stops_with_a_report(comm):
    """A law whose residual is NaN past tr ε = ε0, pulled (uniaxial strain) to 2 ε0 in steps of 0.3: no
    exception; the stepper cuts back towards fraction 1/2 (ε0), stops at its minimum step with a report,
    and leaves the last converged state: the displacement of the last recorded step, exactly, whose
    reaction is the closed form M ε sqrt(1 − ε/ε0) (homogeneous: 1e-10; measured 5e-15). The residual
    at the next load is indeed NaN."""
    eps0 = 1e-3
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    scene = Scene(domain, SqrtLaw(eps0), lateral_rollers(), [Displacement(Face("zmax"), 2, 2 * eps0)],
                  name="nan_law")
    states = []
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.3, max_step=0.3, min_step=0.3 / 32),
                         on_step=lambda r: states.append(scene.u.x.array.copy())).run()
    assert not report.completed
    assert "no convergence" in report.failure and "minimum step" in report.failure
    assert 0.45 < report.final_fraction < 0.5 and report.records
    assert not report.last_result.converged
    np.testing.assert_array_equal(scene.u.x.array, states[-1])
    strain = report.final_fraction * 2 * eps0
    M = constrained_modulus(E, NU)
    assert scene.reactions()[0] == pytest.approx(M * strain * np.sqrt(1 - strain / eps0), rel=1e-10)
    scene.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 1.2 * eps0 * x[2]]))
    scene.set_load(0.6)
    assert np.isnan(scene.solver.residual_norm())


@pytest.mark.parametrize("change, named", [(["--cells", "3"], "cells"), (["--rtol", "1e-3"], "rtol"),
                                           ("garbage", "unreadable checkpoint")])
def test_restart_from_another_run_is_refused(change, named, shared_tmp, comm):
    """A checkpoint written with other options (another mesh: its arrays would not fit this one), or a
    damaged one, is refused with the restart named and the differing option or the damage, before any
    state is loaded; the checkpoint is left as it was."""
    from cases.sneddon_penny import main

    first = Path(shared_tmp) / "restart_source"
    if not (first / "checkpoint" / "state.json").exists():
        assert main(["--cells", "2", "--steps", "2", "--checkpoint-every", "1", "--out", str(first)]) == 0
    comm.barrier()
    source = first
    if change == "garbage":
        source = Path(shared_tmp) / "restart_damaged"
        if comm.rank == 0:
            (source / "checkpoint").mkdir(parents=True, exist_ok=True)
            (source / "checkpoint" / "state.json").write_text("{not json")
        comm.barrier()
        change = []
    before = (source / "checkpoint" / "state.json").read_bytes()
    with pytest.raises(ParameterError, match=rf"restart = .*{named}"):
        main(["--cells", "2", "--steps", "2", *change, "--restart", str(source),
              "--out", str(Path(shared_tmp) / "restart_target")])
    assert (source / "checkpoint" / "state.json").read_bytes() == before


def test_a_checkpoint_older_than_a_parameter_resumes_and_one_newer_is_refused(shared_tmp, comm, capsys):
    """A checkpoint that does not record a solver knob added since (`stall_window`) resumes with the
    value given now, named on rank 0. One that records a parameter this version does not know is
    refused, naming it."""
    from cases.sneddon_penny import main

    first = Path(shared_tmp) / "restart_source_versions"
    if not (first / "checkpoint" / "state.json").exists():
        assert main(["--cells", "2", "--steps", "2", "--checkpoint-every", "1", "--max-steps", "1",
                     "--out", str(first)]) == 0
    comm.barrier()
    state = json.loads((first / "checkpoint" / "state.json").read_text())
    older, newer = (Path(shared_tmp) / name for name in ("restart_older", "restart_newer"))
    if comm.rank == 0:
        edits = ((older, lambda p: p.pop("stall_window")), (newer, lambda p: p.update(retired=1)))
        for target, edit in edits:
            shutil.copytree(first / "checkpoint", target / "checkpoint", dirs_exist_ok=True)
            edited = json.loads(json.dumps(state))
            edit(edited["parameters"])
            (target / "checkpoint" / "state.json").write_text(json.dumps(edited))
    comm.barrier()
    capsys.readouterr()
    assert main(["--cells", "2", "--steps", "2", "--restart", str(older),
                 "--out", str(Path(shared_tmp) / "restart_older_out")]) == 0
    said = capsys.readouterr().out
    assert ("restart: parameters newer than the checkpoint, now stall_window = 4" in said) == (comm.rank == 0)
    with pytest.raises(ParameterError, match=r"restart = .*records retired, which this version does not"):
        main(["--cells", "2", "--steps", "2", "--restart", str(newer),
              "--out", str(Path(shared_tmp) / "restart_newer_out")])


def test_a_checkpoint_without_a_state_entry_resumes_only_if_it_is_registered(shared_tmp, comm):
    """A checkpoint whose stepper state lacks an entry added since and registered with what its
    absence stands for (`stepping.ADDED_STATE`: `failed_load`, None) resumes; one that lacks an
    unregistered entry (`peak_force`) is refused with the entry named, not resumed with a guess."""
    from cases.sneddon_penny import main
    from rockfrac_fx.stepping import ADDED_STATE

    assert ADDED_STATE == {"failed_load": None}
    first = Path(shared_tmp) / "restart_source_entries"
    if not (first / "checkpoint" / "state.json").exists():
        assert main(["--cells", "2", "--steps", "2", "--checkpoint-every", "1", "--max-steps", "1",
                     "--out", str(first)]) == 0
    comm.barrier()
    targets = {entry: Path(shared_tmp) / f"restart_without_{entry}"
               for entry in ("failed_load", "peak_force")}
    if comm.rank == 0:
        for entry, target in targets.items():
            shutil.copytree(first / "checkpoint", target / "checkpoint", dirs_exist_ok=True)
            state = json.loads((first / "checkpoint" / "state.json").read_text())
            del state["parts"]["stepper"][entry]
            (target / "checkpoint" / "state.json").write_text(json.dumps(state))
    comm.barrier()
    assert main(["--cells", "2", "--steps", "2", "--restart", str(targets["failed_load"]),
                 "--out", str(Path(shared_tmp) / "restart_without_failed_load_out")]) == 0
    with pytest.raises(ParameterError, match=r"restart = .*no state entry 'peak_force'"):
        main(["--cells", "2", "--steps", "2", "--restart", str(targets["peak_force"]),
              "--out", str(Path(shared_tmp) / "restart_without_peak_force_out")])


def test_a_parameter_newer_than_the_checkpoint_resumes_only_as_what_its_absence_stands_for():
    """The rules of `restart_parameters`, on parameter dicts: a registered solver knob takes any value;
    a registered scene parameter only the value the checkpoint was computed with (`platens`: the
    rollers case 1 had before it, which is still its default); a free option may be absent from
    either side; an unregistered newer one, a changed recorded one and a retired one (even one
    recorded as None) are refused, naming them."""
    from cases.two_horizontal_cracks import parser as case_1_parser
    from rockfrac_fx.run import ADDED_KNOBS, ADDED_PARAMETERS, restart_parameters

    assert "stall_window" in ADDED_KNOBS
    assert ADDED_PARAMETERS["platens"] == case_1_parser().get_default("platens") == "rollers"
    saved = {"steps": 10, "out": "a"}
    assert restart_parameters(saved, {"steps": 10, "out": "b", "stall_window": 0}, "r") == ["stall_window"]
    assert restart_parameters(saved, {"steps": 10, "platens": "rollers"}, "r") == ["platens"]
    assert restart_parameters(saved, {"steps": 10, "out": "b", "max_steps": 3}, "r") == []
    assert restart_parameters({"steps": 10, "max_steps": 3}, {"steps": 10}, "r") == []
    with pytest.raises(ParameterError, match=r"predates platens and was computed with platens = "
                                             r"'rollers' \(now 'clamped'\)"):
        restart_parameters(saved, {"steps": 10, "platens": "clamped"}, "r")
    with pytest.raises(ParameterError, match=r"does not record cells, so what it was computed with"):
        restart_parameters(saved, {"steps": 10, "cells": 4}, "r")
    with pytest.raises(ParameterError, match=r"other parameters \(cells, steps\)"):
        restart_parameters({"steps": 10, "cells": 4}, {"steps": 11, "cells": 5}, "r")
    with pytest.raises(ParameterError, match=r"records friction, which this version does not have"):
        restart_parameters({"steps": 10, "friction": None}, {"steps": 10}, "r")


def test_output_outside_the_shared_directories_is_refused(monkeypatch, tmp_path):
    """Inside the root filesystem (bin/fx sets ROCKFRAC_SHARED_DIRS) an output directory the host cannot
    see is refused, naming the option and the shared directories; one inside them is accepted."""
    from rockfrac_fx.validate import check_output_dir

    monkeypatch.setenv("ROCKFRAC_SHARED_DIRS", f"{tmp_path / 'shared'}{os.pathsep}/tmp/none-such")
    assert check_output_dir("out", str(tmp_path / "shared" / "run")) == str(tmp_path / "shared" / "run")
    with pytest.raises(ParameterError, match=r"out = .*outside the directories .*shared"):
        check_output_dir("out", str(tmp_path / "elsewhere"))
