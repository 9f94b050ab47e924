"""The VMIB Newton iteration's assembly, measured: the form path against the expression path.

    bin/fx python3 bench/vmib_assembly.py            # full run (a few minutes on a 2-core machine)
    bin/fx python3 bench/vmib_assembly.py --quick    # smoke run (one small rule, small mesh)
    make bench

VMIB(assembly="form") expands the sphere sum inside every element tensor; VMIB(assembly="expression")
evaluates σ and C = ∂σ/∂ε once per cell into DG0 fields (rockfrac_fx.materials.cell_stress) that the
forms read. For each rule this measures, on a box mesh with one quadrature point per cell at a
uniaxial strain of 0.8 ε_t with the history committed there (every bond active, as in
bench/sphere_rules.py), timed interleaved so that drifts of a shared machine hit all alike:

1. the Jacobian: the form path's assembly; the expression path's tangent Expression (into the field)
   plus the assembly of the form that reads it; the linear elastic Jacobian on the same mesh (the
   floor: the same 12×12 element matrices and insertions without any law). Quoted per cell-direction
   (time / (cells × directions stored)), in total and net of the elastic assembly;
2. the residual: the form path's vector against the stress Expression plus its vector;
3. the answers: the two Jacobians and residuals agree (relative difference, recorded);
4. compile: the wall time to compile each path's Newton forms and Expressions for the default rule
   with a fresh (empty) JIT cache;
5. a load step: one pre-peak load step of a bar on rollers (Newton from the previous state, LU) per
   path, over one linear elastic assembly + LU solve on the same mesh.

CPU times of this single-threaded process (`time.process_time`; the wall times are in the JSON).
Outputs: bench/results/vmib_assembly.json and docs/vmib_assembly.md (written by this script). Serial.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # `python3 bench/vmib_assembly.py` from anywhere
    sys.path.insert(0, str(REPO))

from bench.sphere_rules import machine_info  # noqa: E402  (after the path fix above)

DEFAULT_RULE = "bazant-oh-21"
FULL_RULES = ["lebedev-14", "bazant-oh-21", "bazant-oh-33", "lebedev-86"]
QUICK_RULES = ["lebedev-14"]
PATHS = ("form", "expression")
TARGET_NS = 100      # issue 11: the Jacobian per cell-direction


def cpu_wall(action) -> tuple[float, float]:
    """(CPU seconds of this process, wall seconds) of `action()`."""
    c, t = time.process_time(), time.perf_counter()
    action()
    return time.process_time() - c, time.perf_counter() - t


def other_benchmarks() -> list[str]:
    """The other bench/ scripts running now (their timings and ours would mix), as `script args`."""
    found = set()
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            args = [a.decode(errors="replace") for a in cmdline.read_bytes().split(b"\0") if a]
        except OSError:
            continue
        if args and Path(args[0]).name.startswith("python"):
            line = " ".join(args[1:])
            if "bench/" in line and "vmib_assembly" not in line:
                found.add(line)
    return sorted(found)


def median(samples: list[tuple[float, float]]) -> dict:
    cpu, wall = (np.array(v) for v in zip(*samples, strict=True))
    return {"cpu_s": cpu.tolist(), "wall_s": wall.tolist(), "median_cpu_s": float(np.median(cpu)),
            "median_wall_s": float(np.median(wall))}


class Box:
    """A unit box of `nodes`³ nodes at a uniaxial strain 0.8 ε_t, and its elastic baseline forms."""

    def __init__(self, nodes: int):
        import dolfinx.fem.petsc
        import ufl
        from dolfinx import fem
        from mpi4py import MPI

        from meshes.box import box_mesh
        from rockfrac_fx import compat
        from rockfrac_fx.form_matrix import FormMatrix
        from rockfrac_fx.materials import elastic
        from rockfrac_fx.materials.vmib import VMIBParameters
        from rockfrac_fx.scene import CELL_QUADRATURE

        self.params = VMIBParameters()
        self.domain = box_mesh(MPI.COMM_SELF, (1.0, 1.0, 1.0), (nodes, nodes, nodes))
        self.cells = compat.owned_cells(self.domain)
        space = compat.vector_space(self.domain)
        self.u = fem.Function(space)
        e0 = 0.8 * self.params.eps_t
        self.u.interpolate(lambda x: np.vstack([e0 * x[0], 0.0 * x[1], 0.0 * x[2]]))
        self.eps = elastic.strain(self.u)
        self.v, self.du = ufl.TestFunction(space), ufl.TrialFunction(space)
        self.dx = ufl.Measure("dx", domain=self.domain, metadata=CELL_QUADRATURE)
        sigma = elastic.stress(self.eps, fem.Constant(self.domain, self.params.E),
                               fem.Constant(self.domain, self.params.nu))
        F = ufl.inner(sigma, elastic.strain(self.v)) * self.dx
        self.elastic = compat.form(ufl.derivative(F, self.u, self.du))
        self.A_elastic = FormMatrix(self.elastic, [])
        self.A_elastic_petsc = dolfinx.fem.petsc.create_matrix(self.elastic)

    def elastic_petsc(self) -> None:
        """The elastic Jacobian through DOLFINx's PETSc assembly (every element matrix inserted with
        MatSetValuesLocal): the reference FormMatrix is measured against."""
        import dolfinx.fem.petsc

        self.A_elastic_petsc.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self.A_elastic_petsc, self.elastic)
        self.A_elastic_petsc.assemble()

    def forms(self, rule, assembly: str):
        """(material, compiled residual, compiled Jacobian, refresh of the residual's fields, refresh of
        the Jacobian's) of VMIB with `assembly`, history committed at the box's strain."""
        import ufl

        from rockfrac_fx import compat
        from rockfrac_fx.materials.elastic import strain
        from rockfrac_fx.materials.vmib import VMIB

        material = VMIB(self.params, rule, assembly=assembly).build(self.domain, self.eps)
        material.hooks.commit()
        cell = material.cell_stress
        if cell is None:
            F = ufl.inner(material.stress, strain(self.v)) * self.dx
            return (material, compat.form(F), compat.form(ufl.derivative(F, self.u, self.du)),
                    lambda: None, lambda: None)
        L = compat.form(cell.virtual_work(strain(self.v)) * self.dx)
        a = compat.form(cell.tangent_work(strain(self.du), strain(self.v)) * self.dx)
        return material, L, a, cell.update_stress, cell.update_tangent


def assembly_speed(box: Box, rule, repeats: int) -> dict:
    """Interleaved timings of the elastic, form and expression Jacobians and residuals for `rule`."""
    import dolfinx.fem.petsc

    from rockfrac_fx import compat
    from rockfrac_fx.form_matrix import FormMatrix

    built = {path: box.forms(rule, path) for path in PATHS}
    A = {path: FormMatrix(built[path][2], []) for path in PATHS}
    b = {path: compat.create_vector(built[path][1]) for path in PATHS}

    def jacobian(path):
        _, _, a, _, refresh = built[path]
        refresh()
        A[path].assemble(a)

    def residual(path):
        _, L, _, refresh, _ = built[path]
        refresh()
        with b[path].localForm() as local:
            local.set(0.0)
        compat.assemble_vector(b[path], L)

    _, _, _, _, refresh_tangent = built["expression"]
    a_fast = built["expression"][2]
    samples = {key: [] for key in ("elastic", "elastic_petsc", "form", "expression",
                                   "expression_tangent_field", "expression_matrix", "form_residual",
                                   "expression_residual")}
    for path in PATHS:                      # warm-up (first assemblies allocate)
        jacobian(path)
        residual(path)
    for _ in range(repeats):
        samples["elastic"].append(cpu_wall(lambda: box.A_elastic.assemble(box.elastic)))
        samples["elastic_petsc"].append(cpu_wall(box.elastic_petsc))
        for path in PATHS:
            samples[path].append(cpu_wall(lambda p=path: jacobian(p)))
            samples[f"{path}_residual"].append(cpu_wall(lambda p=path: residual(p)))
        samples["expression_tangent_field"].append(cpu_wall(refresh_tangent))
        samples["expression_matrix"].append(cpu_wall(lambda: A["expression"].assemble(a_fast)))
    D = A["form"].mat.copy()
    D.axpy(-1.0, A["expression"].mat)
    reference = dolfinx.fem.petsc.assemble_matrix(a_fast)
    reference.assemble()
    reference.axpy(-1.0, A["expression"].mat)
    agreement = {"jacobian": D.norm() / A["form"].mat.norm(),
                 "residual": (b["form"] - b["expression"]).norm() / b["form"].norm(),
                 "petsc_assembly": reference.norm() / A["expression"].mat.norm()}
    for matrix in (D, reference):
        matrix.destroy()
    for path in PATHS:
        A[path].destroy()
        b[path].destroy()
    times = {key: median(values) for key, values in samples.items()}
    m, n = rule.num_directions, box.cells
    per = {key: value["median_cpu_s"] / (n * m) * 1e9 for key, value in times.items()}
    elastic = per["elastic"]
    return {"directions": m, "cells": n, "times": times, "ns_per_cell_direction": per,
            "net_ns_per_cell_direction": {path: per[path] - elastic for path in PATHS},
            "ratio_to_elastic": {path: times[path]["median_cpu_s"] / times["elastic"]["median_cpu_s"]
                                 for path in PATHS},
            "speedup": times["form"]["median_cpu_s"] / times["expression"]["median_cpu_s"],
            "residual_speedup": (times["form_residual"]["median_cpu_s"]
                                 / times["expression_residual"]["median_cpu_s"]),
            "agreement": agreement}


def compile_times(rule_name: str) -> dict:
    """Wall time of building each path's Newton forms (and Expressions) on a tiny mesh with a fresh JIT
    cache: what the first run of a rule on a machine pays (the cache keeps it afterwards). Each in a
    subprocess whose JIT cache (under XDG_CACHE_HOME, read when DOLFINx is imported) is empty."""
    out = {}
    for path in PATHS:
        tmp = tempfile.mkdtemp(prefix="rockfrac-bench-jit-")
        try:
            run = subprocess.run([sys.executable, __file__, "--compile", rule_name, path], check=True,
                                 capture_output=True, text=True, env=os.environ | {"XDG_CACHE_HOME": tmp})
            out[path] = float(run.stdout.split()[-1])
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return out


def compile_once(rule_name: str, path: str) -> float:
    """Seconds to build `path`'s Newton forms for `rule_name` on a tiny mesh (the `--compile` child)."""
    from rockfrac_fx.sphere import get_rule

    rule = get_rule(rule_name)
    t = time.perf_counter()
    Box(3).forms(rule, path)
    return time.perf_counter() - t


def load_step(nodes: int, rule_name: str, steps: int) -> dict:
    """Pre-peak load steps of a unit bar on rollers pulled along z (mean strain 0.4 ε_t, then `steps`
    steps of 0.05 ε_t up to below the bond peak) on each path, and a linear elastic assembly + LU solve
    on the same mesh and conditions, timed interleaved (each step on every path, then the elastic
    solve), so that a drift of the machine hits all alike."""
    from mpi4py import MPI

    from meshes.box import box_mesh
    from rockfrac_fx.loading import Displacement, Face, Fixed
    from rockfrac_fx.materials.elastic import Elastic
    from rockfrac_fx.materials.vmib import VMIB, VMIBParameters
    from rockfrac_fx.scene import Scene
    from rockfrac_fx.sphere import get_rule

    p = VMIBParameters()
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    total = 1.0 * p.eps_t            # fraction f: mean strain f ε_t

    def scene(law):
        domain = box_mesh(MPI.COMM_SELF, (1.0, 1.0, 1.0), (nodes, nodes, nodes))
        return Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, total)], name="bench_step")

    scenes = {path: scene(VMIB(p, get_rule(rule_name), assembly=path)) for path in PATHS}
    for s in scenes.values():
        s.set_load(0.4)
        assert s.solver.solve().converged
        s.hooks.commit()
    el = scene(Elastic(p.E, p.nu))
    el.set_load(0.5)
    n = el.newton
    ksp = n.create_ksp()

    def assemble_and_solve():
        n.assemble_tangent()
        n.assemble_residual(n.b)
        ksp.setOperators(n.A, n.A)
        ksp.solve(n.b, n.x)

    assemble_and_solve()                 # warm-up
    fractions = [0.4 + 0.05 * k for k in range(1, steps + 1)]
    records = {path: [] for path in PATHS}
    elastic = []
    for fraction in fractions:
        for path, s in scenes.items():
            s.set_load(fraction)
            results = []
            cpu, wall = cpu_wall(lambda s=s, out=results: out.append(s.solver.solve()))
            assert results[0].converged
            s.hooks.commit()
            records[path].append({"cpu_s": cpu, "wall_s": wall, "iterations": results[0].iterations,
                                  "reaction": s.reactions()[0]})
        elastic.append(cpu_wall(assemble_and_solve))
    ksp.destroy()
    out = {"nodes": nodes, "rule": rule_name, "fractions": fractions, "elastic": median(elastic),
           "dofs": el.space.dofmap.index_map.size_global * 3}
    for path in PATHS:
        cpu = float(np.median([r["cpu_s"] for r in records[path]]))
        out[path] = {"steps": records[path], "median_cpu_s": cpu,
                     "ratio_to_elastic": cpu / out["elastic"]["median_cpu_s"]}
    return out


def write_markdown(res: dict, md_path: Path, json_path: Path) -> None:
    rows = res["rules"]
    date = res["date"][:10]
    step = res["load_step"]
    L = [
        "# VMIB assembly: the form path against the expression path, measured",
        "",
        f"Written by `bench/vmib_assembly.py` on {date}; every number is in `{_shown(json_path)}`. "
        f"Machine: {res['machine']['cpu']} ({res['machine']['cpu_count']} cores), DOLFINx "
        f"{res['machine']['dolfinx']}, JIT flags `{' '.join(res['machine']['jit_compile_args'])}`; "
        f"1-min load average {res['machine']['load_average_at_start'][0]:.1f} at the start and "
        f"{res['machine']['load_average'][0]:.1f} at the end. Run time {res['runtime_s'] / 60:.1f} min. "
        + ("Other benchmarks ran meanwhile: " + "; ".join(f"`{c}`" for c in res["other_benchmarks"])
           + " (the timings mix)." if res["other_benchmarks"] else "No other benchmark ran meanwhile."),
        "",
        "`--vmib-assembly form` expands the sphere sum inside every element tensor; `--vmib-assembly "
        "expression` (the default) evaluates σ and C = ∂σ/∂ε once per cell into DG0 fields that the "
        "forms read (docs/design.md, \"The fast VMIB assembly\").",
        "",
        f"## Jacobian and residual, per cell-direction ({res['config']['nodes']}³-node box, "
        f"{rows[0]['speed']['cells']:,} tetrahedra, uniaxial strain 0.8 ε_t, history committed there)",
        "",
        "| rule | directions | form Jacobian [ns/cd] | expression Jacobian [ns/cd] | of which the tangent "
        "Expression | of which the field form's assembly | elastic Jacobian [ns/cd] | elastic through PETSc "
        "insertion [ns/cd] | net form / expression "
        "[ns/cd] | Jacobian speed-up | residual speed-up | agreement (Jacobian / residual) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        sp = r["speed"]
        per, net = sp["ns_per_cell_direction"], sp["net_ns_per_cell_direction"]
        L.append(f"| {r['name']} | {sp['directions']} | {per['form']:.0f} | {per['expression']:.0f} | "
                 f"{per['expression_tangent_field']:.0f} | {per['expression_matrix']:.0f} | "
                 f"{per['elastic']:.0f} | {per['elastic_petsc']:.0f} | "
                 f"{net['form']:.0f} / {net['expression']:.0f} | "
                 f"{sp['speedup']:.2f}× | {sp['residual_speedup']:.2f}× | "
                 f"{sp['agreement']['jacobian']:.1e} / {sp['agreement']['residual']:.1e} |")
    L += [
        "",
        "Every matrix is assembled as the solvers assemble it, through `FormMatrix` (DOLFINx's own CSR "
        "matrix, its values then moved into the PETSc matrix row by row; docs/design.md, \"Matrix "
        "assembly\"); the column *elastic through PETSc insertion* is the same elastic Jacobian assembled "
        "by DOLFINx's PETSc assembly, which inserts every element matrix into PETSc.",
        "",
        "ns/cd: the median CPU time of one assembly over (cells × directions stored); *net*: minus the "
        "elastic Jacobian's, the part a law's directions cost; the expression Jacobian is its tangent "
        "Expression plus the assembly of the form that reads the field (both columns timed separately "
        f"as well); medians of {res['config']['repeats']} interleaved repeats. *Agreement*: ‖A_form − "
        "A_expression‖/‖A_form‖ (Frobenius) and the same for the residual vectors. On a shared virtual "
        "machine the absolute times move from run to run (a run can be slowed throughout); the "
        "speed-ups and the ratios to the elastic assembly, timed interleaved, are the numbers to compare.",
        "",
        f"Compile (fresh JIT cache, {res['compile_rule']}, wall time of building each path's Newton forms "
        "on a tiny mesh): " + ", ".join(f"{path} {res['compile'][path]:.1f} s" for path in PATHS) + ". "
        "The expression path compiles its σ and C Expressions there and the loading tangent's on first "
        "use (path following), the form path its residual and Jacobian there and the loading tangent's "
        "form on first use; both compile the UFL residual again for the reactions.",
        "",
        f"## A load step ({step['nodes']}³-node bar on rollers, {step['dofs']:,} unknowns, {step['rule']}, "
        "LU)",
        "",
        "| path | Newton iterations per step | median CPU per step [s] | over one elastic assembly + solve |",
        "|---|---|---:|---:|",
    ]
    for path in PATHS:
        s = step[path]
        its = ", ".join(str(r["iterations"]) for r in s["steps"])
        L.append(f"| {path} | {its} | {s['median_cpu_s']:.3f} | {s['ratio_to_elastic']:.2f}× |")
    L += [
        "",
        f"Pre-peak steps from a mean strain of 0.4 ε_t in steps of 0.05 ε_t; the elastic reference is one "
        f"Jacobian and residual assembly and one MUMPS factorisation and solve on the same mesh "
        f"(median {step['elastic']['median_cpu_s']:.3f} s), timed after each step (steps and elastic "
        f"solves interleaved). Reactions of the two paths agree to "
        f"{res['load_step_agreement']:.1e} (relative).",
        "",
        "## Reading it",
        "",
    ]
    L += reading(res)
    md_path.write_text("\n".join(L) + "\n")


def reading(res: dict) -> list[str]:
    """The conclusions, every number computed from the measured rows."""
    rows = res["rules"]
    by = {r["name"]: r["speed"] for r in rows}
    L = []
    if DEFAULT_RULE in by:
        sp = by[DEFAULT_RULE]
        per, net = sp["ns_per_cell_direction"], sp["net_ns_per_cell_direction"]
        L.append(f"- {DEFAULT_RULE} (the default rule): the Jacobian costs {per['expression']:.0f} ns per "
                 f"cell-direction on the expression path against {per['form']:.0f} on the form path "
                 f"({sp['speedup']:.2f}×); net of the elastic assembly ({per['elastic']:.0f} ns/cd, which "
                 f"any law pays) {net['expression']:.0f} against {net['form']:.0f}. The tangent Expression "
                 f"alone is {per['expression_tangent_field']:.0f} ns/cd; the rest is the assembly of a "
                 "12×12 element matrix from a 6×6 field, about the elastic one.")
        L.append(f"- The residual costs about the same on both paths (form / expression "
                 f"{sp['residual_speedup']:.2f}): {per['form_residual']:.0f} against "
                 f"{per['expression_residual']:.0f} ns/cd, the stress Expression taking the place of the "
                 "form's own sum, at a fraction of the Jacobian's cost either way.")
        verdict = "meets" if net["expression"] <= TARGET_NS else "misses"
        total = "meets" if per["expression"] <= TARGET_NS else "misses"
        L.append(f"- Against the target of {TARGET_NS} ns per cell-direction (issue 11): the law's part "
                 f"(net) {verdict} it; the whole Jacobian {total} it at {sp['directions']} directions, "
                 f"where the elastic assembly alone is {per['elastic']:.0f} ns/cd.")
    big = max(rows, key=lambda r: r["speed"]["directions"])["speed"]
    L.append(f"- The saving grows with the directions: {big['directions']} directions "
             f"{big['ns_per_cell_direction']['expression']:.0f} against "
             f"{big['ns_per_cell_direction']['form']:.0f} ns/cd ({big['speedup']:.2f}×), the field form's "
             "assembly being the same for every rule.")
    step = res["load_step"]
    L.append(f"- A pre-peak load step: {step['expression']['ratio_to_elastic']:.2f}× one elastic assembly + "
             f"solve on the expression path, {step['form']['ratio_to_elastic']:.2f}× on the form path "
             "(LU factorisations are the same on both and weigh more the larger the mesh).")
    worst = max(max(r["speed"]["agreement"][k] for k in ("jacobian", "residual")) for r in rows)
    L.append(f"- The two paths assemble the same matrices and vectors: at most {worst:.1e} apart (round-off; "
             "tests/test_vmib_fast.py holds them to 1e-12).")
    if DEFAULT_RULE in by:
        sp = by[DEFAULT_RULE]
        per = sp["ns_per_cell_direction"]
        L.append(f"- `FormMatrix` against DOLFINx's PETSc assembly, the elastic Jacobian: "
                 f"{per['elastic']:.0f} against {per['elastic_petsc']:.0f} ns/cd "
                 f"({per['elastic_petsc'] / per['elastic']:.2f}× "
                 "faster); most of the PETSc route's time is the insertion of the 12×12 element matrices. "
                 "The matrices agree to "
                 f"{max(r['speed']['agreement']['petsc_assembly'] for r in rows):.1e} (one process: the same "
                 "sums in the same order).")
    return L


def _shown(path: Path) -> str:
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="smoke run: one small rule, small mesh")
    ap.add_argument("--nodes", type=int, default=None, help="box nodes per side (default 16, quick 6)")
    ap.add_argument("--repeats", type=int, default=None, help="timed repeats (default 15, quick 3)")
    ap.add_argument("--out-dir", default=None,
                    help="write the JSON and the markdown here instead of bench/results and docs")
    ap.add_argument("--compile", nargs=2, metavar=("RULE", "PATH"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.compile:
        print(compile_once(*args.compile))
        return 0
    from rockfrac_fx.sphere import get_rule

    t_start = time.perf_counter()
    load_start = list(os.getloadavg())
    concurrent = other_benchmarks()
    nodes = args.nodes or (6 if args.quick else 16)
    repeats = args.repeats or (3 if args.quick else 15)
    names = QUICK_RULES if args.quick else FULL_RULES
    out_dir = Path(args.out_dir) if args.out_dir else (REPO / "bench/results/quick" if args.quick else None)
    json_path = (out_dir or REPO / "bench/results") / "vmib_assembly.json"
    md_path = (out_dir / "vmib_assembly.md") if out_dir else REPO / "docs/vmib_assembly.md"
    for p in (json_path, md_path):
        p.parent.mkdir(parents=True, exist_ok=True)

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

    box = Box(nodes)
    log(f"box {nodes}^3 nodes, {box.cells} cells")
    rows = []
    for name in names:
        sp = assembly_speed(box, get_rule(name), repeats)
        per = sp["ns_per_cell_direction"]
        log(f"{name:14s} m={sp['directions']:3d}: Jacobian form {per['form']:.0f}, expression "
            f"{per['expression']:.0f} ({per['expression_tangent_field']:.0f} + "
            f"{per['expression_matrix']:.0f}), "
            f"elastic {per['elastic']:.0f} ns/cd; residual speed-up {sp['residual_speedup']:.2f}; agreement "
            f"{sp['agreement']['jacobian']:.1e}")
        rows.append({"name": name, "speed": sp})
    rule = QUICK_RULES[0] if args.quick else DEFAULT_RULE
    compile_s = compile_times(rule)
    log(f"compile ({rule}, fresh cache): {compile_s}")
    step = load_step(6 if args.quick else 10, rule, 2 if args.quick else 8)
    reactions = {path: np.array([r["reaction"] for r in step[path]["steps"]]) for path in PATHS}
    difference = np.abs(reactions["form"] - reactions["expression"]).max()
    agreement = float(difference / np.abs(reactions["form"]).max())
    log(f"load step: form {step['form']['ratio_to_elastic']:.2f}x, expression "
        f"{step['expression']['ratio_to_elastic']:.2f}x elastic; reactions agree to {agreement:.1e}")
    res = {"benchmark": "vmib_assembly",
           "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
           "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
           "machine": machine_info() | {"load_average_at_start": load_start},
           "config": {"quick": args.quick, "nodes": nodes, "repeats": repeats, "timer": "CPU (process_time)",
                      "assembly_strain": "uniaxial, eps_xx = 0.8 eps_t, history committed",
                      "quadrature_degree": 1},
           "other_benchmarks": sorted(set(concurrent + other_benchmarks())),
           "rules": rows, "compile": compile_s, "compile_rule": rule, "load_step": step,
           "load_step_agreement": agreement}
    res["runtime_s"] = time.perf_counter() - t_start
    json_path.write_text(json.dumps(res, indent=1) + "\n")
    write_markdown(res, md_path, json_path)
    log(f"wrote {json_path}, {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
