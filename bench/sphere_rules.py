"""The speed/accuracy trade of the VMIB sphere rule, measured.

    bin/fx python3 bench/sphere_rules.py            # full run (~10-15 min on a 2-core machine)
    bin/fx python3 bench/sphere_rules.py --quick    # smoke run (3 small rules, small mesh, ~30 s)
    make bench

For every shipped sphere rule (all of `rule_names()` plus a few product rules) it measures

1. accuracy -- the peak stress of a material point (rockfrac_fx.point.vmib_point + drive, the compiled
   UFL law the scenes assemble) on the paths uniaxial-strain, uniaxial-stress and shear (its first,
   shallow peak: see PATH_RANGE), as relative errors against a high-order reference; and the anisotropy:
   the spread of the uniaxial peaks over several loading directions (the strain path rotated through
   `Rotated`, a PointLaw wrapper that feeds R ε Rᵀ to the law and returns Rᵀ σ R), since a finite rule
   makes VMIB slightly anisotropic;
2. speed -- the time to assemble the VMIB Jacobian on a box mesh (meshes.box.box_mesh, one quadrature
   point per cell, uniaxial strain 0.8 ε_t so that every bond is active, the irreversible history field
   of VMIB.build), as the median of repeated assemblies, per cell-direction, and as a ratio to the linear
   elastic Jacobian on the same mesh, timed interleaved with it; the form compile time is measured
   separately with a fresh (empty) JIT cache directory so that a warm cache cannot hide it.

The references (up to 9,216 directions) are far too large to compile as UFL, so they are evaluated by
`NumpyVMIB`, a NumPy transcription of the same formulas (rockfrac_fx.materials.vmib), driven by the same
`drive`. The transcription is checked against the UFL law on every benchmarked rule (the peaks must agree
to ~1e-10) and the reference against a larger one (convergence). The shear path needs a special
reference: its integrand jumps where ε_n changes sign (ε_b switches from ε_t to ε_c, paper eq. 2 as
written), i.e. on the planes x = 0 and y = 0, so plain product rules converge only like 1/n there. The
shear reference is a product rule split at those planes (Gauss-Legendre in φ on each quadrant), which
converges spectrally.

Outputs: bench/results/sphere_rules.json (every number, machine, date), docs/sphere_rules.md (table and
recommendation, written by this script) and docs/sphere_rules.png (error vs cost). Serial only.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:  # `python3 bench/sphere_rules.py` from anywhere
    sys.path.insert(0, str(REPO))

PATHS = ("uniaxial-strain", "uniaxial-stress", "shear")
UNIAXIAL = ("uniaxial-strain", "uniaxial-stress")
# first maximum strain tried (units of ε_t) and strain increment (units of ε_t) per path
# Shear: VMIB (with ε_c = 10 ε_t) hardly softens in pure shear -- the stress reaches a shallow first
# peak near γ_xy ≈ 3.5 ε_t, dips by 0.3 %, then rises for good as the compressed bonds (strain scale ε_c)
# take over -- so its measure is that first peak, searched for up to 5 ε_t only.
PATH_RANGE = {"uniaxial-strain": 2.0, "uniaxial-stress": 1.6, "shear": 5.0}
PATH_STEP = {"uniaxial-strain": 0.005, "uniaxial-stress": 0.005, "shear": 0.01}

FULL_RULES = None  # None: every rule of rule_names() ...
FULL_PRODUCTS = ["product-4x8", "product-6x12", "product-8x16"]  # ... plus these
QUICK_RULES = ["lebedev-6", "lebedev-14", "bazant-oh-21"]

# Loading directions of the anisotropy study (normalised below). The fixed rules are invariant under the
# octahedral group, so x, y and z are equivalent for them; the product rules have their axis along z.
DIRECTIONS = {
    "x": (1.0, 0.0, 0.0),
    "z": (0.0, 0.0, 1.0),
    "xy": (1.0, 1.0, 0.0),
    "xz": (1.0, 0.0, 1.0),
    "xyz": (1.0, 1.0, 1.0),
    "123": (1.0, 2.0, 3.0),
    "generic": (0.31, -0.72, 0.55),
}
QUICK_DIRECTIONS = ["x", "xyz"]


# --------------------------------------------------------------------------------------------------
# Material-point drivers
# --------------------------------------------------------------------------------------------------


def frame(direction) -> np.ndarray:
    """Rotation R (columns an orthonormal right-handed frame) with R e_x = direction/|direction|."""
    n = np.asarray(direction, dtype=np.float64)
    n = n / np.linalg.norm(n)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t1 = a - (a @ n) * n
    t1 /= np.linalg.norm(t1)
    return np.column_stack([n, t1, np.cross(n, t1)])


class Rotated:
    """A point law seen in a rotated frame: local strain ε' ↦ global R ε' Rᵀ, stress σ' = Rᵀ σ R.

    Has the stress/tangent/commit interface `rockfrac_fx.point.drive` uses, so drive(Rotated(law, R), path)
    loads the material along R e_x (uniaxial paths) instead of e_x.
    """

    def __init__(self, law, R: np.ndarray):
        self.law = law
        self.R = np.asarray(R, dtype=np.float64)

    def _global(self, eps: np.ndarray) -> np.ndarray:
        return self.R @ eps @ self.R.T

    def stress(self, eps: np.ndarray) -> np.ndarray:
        return self.R.T @ self.law.stress(self._global(eps)) @ self.R

    def tangent(self, eps: np.ndarray) -> np.ndarray:
        R = self.R
        return np.einsum("ai,bj,ck,dl,abcd->ijkl", R, R, R, R, self.law.tangent(self._global(eps)),
                         optimize=True)

    def commit(self, eps: np.ndarray) -> None:
        self.law.commit(self._global(eps))


def reset(law) -> None:
    """Back to the virgin state (κ_max = 0): a PointLaw, a NumpyVMIB or a Rotated one."""
    if isinstance(law, Rotated):
        reset(law.law)
    elif isinstance(law, NumpyVMIB):
        law.kappa_max[:] = 0.0
    elif getattr(law, "state", None) is not None:
        law.state.value[:] = 0.0


class NumpyVMIB:
    """NumPy transcription of rockfrac_fx.materials.vmib.stress with the bond history of vmib_point.

    Any rule given as (directions, weights) with Σ w = 4π over an even integrand: a halved rule with
    doubled weights or a full one. The tangent is a central difference (drive only needs it for the
    Newton iteration of the lateral strains of uniaxial-stress, whose converged point does not depend on it).
    """

    def __init__(self, params, directions: np.ndarray, weights: np.ndarray, fd_step: float = 1e-4):
        from rockfrac_fx.materials.vmib import bond_stiffness

        self.p = params
        self.D = np.asarray(directions, dtype=np.float64)
        self.W = np.asarray(weights, dtype=np.float64)
        self.k, self.r = bond_stiffness(params.E, params.nu)
        self.kappa_max = np.zeros(self.W.shape)
        self.h = fd_step * params.eps_t
        pert = []
        for a in range(3):
            for b in range(a, 3):
                d = np.zeros((3, 3))
                d[a, b] = d[b, a] = self.h
                pert.append((a, b, d))
        self._pert = pert
        self._dpert = np.array([d for _, _, d in pert])

    def _kinematics(self, eps: np.ndarray):
        """eps (B, 3, 3) -> ε_n (B, m), γ (B, m, 3), q (B, m)."""
        p = self.p
        ex = np.einsum("bij,mj->bmi", eps, self.D)
        en = np.einsum("bmi,mi->bm", ex, self.D)
        g = ex - en[..., None] * self.D
        g2 = np.einsum("bmi,bmi->bm", g, g)
        eb = np.where(en >= 0.0, p.eps_t, p.eps_c)
        q = (np.abs(en) / eb) ** p.n + (g2 / eb**2) ** p.n
        return en, g, q

    def _stress(self, eps: np.ndarray) -> np.ndarray:
        en, g, q = self._kinematics(eps)
        q = np.maximum(q, self.kappa_max**self.p.n)
        f_min = getattr(self.p, "f_min", 0.0)  # residual integrity f_r = f_min + (1 − f_min) f
        wf = self.W * (f_min + (1.0 - f_min) * np.exp(-self.p.c * q))
        s = self.k * np.einsum("bm,mi,mj->bij", wf * en, self.D, self.D)
        sg = np.einsum("bm,mi,bmj->bij", wf, self.D, g)
        return s + 0.5 * self.r * (sg + np.swapaxes(sg, 1, 2))

    def stress(self, eps: np.ndarray) -> np.ndarray:
        return self._stress(np.asarray(eps)[None])[0]

    def tangent(self, eps: np.ndarray) -> np.ndarray:
        eps = np.asarray(eps)
        s = self._stress(np.concatenate([eps + self._dpert, eps - self._dpert]))
        n = len(self._pert)
        C = np.zeros((3, 3, 3, 3))
        for i, (a, b, _) in enumerate(self._pert):
            ds = (s[i] - s[n + i]) / (2.0 * self.h)
            if a == b:
                C[:, :, a, b] = ds
            else:  # drive adds C[..., a, b] + C[..., b, a] for the symmetric strain pair
                C[:, :, a, b] = C[:, :, b, a] = 0.5 * ds
        return C

    def commit(self, eps: np.ndarray) -> None:
        _, _, q = self._kinematics(np.asarray(eps)[None])
        np.maximum(self.kappa_max, q[0] ** (1.0 / self.p.n), out=self.kappa_max)


def split_product_rule(n_theta: int, n_phi: int) -> SimpleNamespace:
    """Full product rule: Gauss-Legendre in cos θ × Gauss-Legendre in φ on each quadrant (n_phi/4 each).

    The panel boundaries φ = 0, π/2, π, 3π/2 are the planes x = 0 and y = 0 where the shear path's
    integrand jumps, so the rule converges spectrally on it (a plain product rule: like 1/n).
    """
    if n_phi % 4:
        raise ValueError("n_phi must be a multiple of 4")
    z, wz = np.polynomial.legendre.leggauss(n_theta)
    t, wt = np.polynomial.legendre.leggauss(n_phi // 4)
    phi = np.concatenate([k * math.pi / 2 + (t + 1) * math.pi / 4 for k in range(4)])
    wphi = np.tile(wt * math.pi / 4, 4)
    Z, P = np.meshgrid(z, phi, indexing="ij")
    s = np.sqrt(1.0 - Z**2)
    dirs = np.column_stack([(s * np.cos(P)).ravel(), (s * np.sin(P)).ravel(), Z.ravel()])
    return SimpleNamespace(name=f"split-product-{n_theta}x{n_phi}", directions=dirs,
                           weights=np.outer(wz, wphi).ravel(), num_directions=dirs.shape[0])


def reference_rule(name: str):
    if name.startswith("split-product-"):
        n_theta, n_phi = (int(v) for v in name.removeprefix("split-product-").split("x"))
        return split_product_rule(n_theta, n_phi)
    from rockfrac_fx.sphere import get_rule

    return get_rule(name)


def first_peak(strain: np.ndarray, stress: np.ndarray) -> dict | None:
    """The first local maximum of |stress| (the strength), refined by the parabola through the three
    samples around it (error O(h³) for a smooth maximum); None if there is none."""
    y = np.abs(np.asarray(stress))
    for k in range(1, len(y) - 1):
        if y[k] >= y[k - 1] and y[k] > y[k + 1]:
            (x0, x1, _), (y0, y1, y2) = strain[k - 1:k + 2], stress[k - 1:k + 2]
            denom = y0 - 2.0 * y1 + y2
            t = 0.5 * (y0 - y2) / denom if denom != 0.0 else 0.0
            return {"strain": float(x1 + t * (x1 - x0)), "stress": float(y1 - 0.25 * (y0 - y2) * t)}
    return None


def measure(law, path: str, eps_t: float, step: float, direction=None) -> dict:
    """The measured stress of `path`, loaded along `direction` (default e_x), from rockfrac_fx.point.drive.

    The first peak (the strength). The strain increment is fixed (step·ε_t); the range starts at
    PATH_RANGE and shrinks when the uniaxial-stress Newton fails past the peak, or grows when no peak is
    inside it -- except in shear, which hardens for good past 5 ε_t: a rule without a shear peak there
    reports its largest stress up to 5 ε_t, flagged "no_peak".
    """
    from rockfrac_fx.point import drive

    h = step * eps_t
    driven = law if direction is None else Rotated(law, frame(direction))
    steps = int(round(PATH_RANGE[path] / step))
    for _ in range(12):
        reset(law)
        try:
            r = drive(driven, path, steps * h, steps)
        except RuntimeError:  # no lateral-stress-free state found well past the peak: stop earlier
            steps = int(steps * 0.85)
            continue
        pk = first_peak(np.array(r["strain"]), np.array(r["stress"]))
        if pk is None and path == "shear":
            k = int(np.argmax(np.abs(r["stress"])))
            return {"stress": r["stress"][k], "strain": r["strain"][k], "steps": steps, "no_peak": True}
        if pk is None:
            steps = int(steps * 1.3) + 2
            continue
        return {"stress": pk["stress"], "strain": pk["strain"], "steps": steps, "max_strain": steps * h}
    raise RuntimeError(f"{path}: could not bracket the peak (direction {direction})")


# --------------------------------------------------------------------------------------------------
# Accuracy
# --------------------------------------------------------------------------------------------------


def references(cfg, params, log) -> dict:
    """Reference peaks (NumPy twin on large rules), with their convergence and isotropy checks."""
    out = {}
    for path in PATHS:
        names = cfg.ref_shear if path == "shear" else cfg.ref_uniaxial
        levels = []
        for name in names:
            rule = reference_rule(name)
            t = time.perf_counter()
            pk = measure(NumpyVMIB(params, rule.directions, rule.weights), path, params.eps_t,
                            PATH_STEP[path])
            levels.append({"rule": name, "directions": int(rule.directions.shape[0]), "peak": pk,
                           "seconds": time.perf_counter() - t})
            log(f"  reference {path:16s} {name:22s} peak {pk['stress']:.10g} Pa "
                f"({time.perf_counter() - t:.1f} s)")
        ref = levels[0]["peak"]["stress"]
        spread = max(abs(lv["peak"]["stress"] - ref) for lv in levels[1:]) / abs(ref)
        out[path] = {"rule": names[0], "peak_stress": ref, "peak_strain": levels[0]["peak"]["strain"],
                     "levels": levels, "convergence": spread}
    # isotropy of the reference itself (it must not show the anisotropy we measure)
    rule = reference_rule(cfg.ref_uniaxial[0])
    twin = NumpyVMIB(params, rule.directions, rule.weights)
    for path in UNIAXIAL:
        dirs = cfg.ref_iso_directions[path]
        vals = {d: measure(twin, path, params.eps_t, PATH_STEP[path], DIRECTIONS[d])["stress"]
                for d in dirs}
        ref = out[path]["peak_stress"]
        vals["x"] = ref
        out[path]["directions"] = vals
        out[path]["anisotropy"] = (max(vals.values()) - min(vals.values())) / abs(ref)
        log(f"  reference {path:16s} anisotropy over {sorted(vals)}: {out[path]['anisotropy']:.2e}")
    return out


def accuracy(name: str, cfg, params, refs: dict, log) -> dict:
    from rockfrac_fx.point import vmib_point
    from rockfrac_fx.sphere import get_rule

    rule = get_rule(name)
    et = params.eps_t
    t = time.perf_counter()
    law = vmib_point(params, name)
    build = time.perf_counter() - t
    res = {"point_law_build_s": build, "paths": {}}
    for path in PATHS:
        ref = refs[path]["peak_stress"]
        pk = measure(law, path, et, PATH_STEP[path])
        fine = measure(law, path, et, PATH_STEP[path] / 2)  # steps doubled: refinement check
        entry = {"peak_stress": pk["stress"], "peak_strain": pk["strain"], "steps": pk["steps"],
                 "error": (pk["stress"] - ref) / ref,
                 "refinement": abs(fine["stress"] - pk["stress"]) / abs(ref)}
        twin = NumpyVMIB(params, rule.directions, rule.weights)
        entry["numpy_twin_peak"] = measure(twin, path, et, PATH_STEP[path])["stress"]
        entry["numpy_twin_discrepancy"] = abs(entry["numpy_twin_peak"] - pk["stress"]) / abs(ref)
        if path in UNIAXIAL:
            vals = {"x": pk["stress"]}
            for d in cfg.directions:
                if d != "x":
                    vals[d] = measure(law, path, et, PATH_STEP[path], DIRECTIONS[d])["stress"]
            entry["directions"] = vals
            entry["direction_errors"] = {d: (v - ref) / ref for d, v in vals.items()}
            entry["anisotropy"] = (max(vals.values()) - min(vals.values())) / abs(ref)
            entry["worst_error"] = max(abs(e) for e in entry["direction_errors"].values())
        res["paths"][path] = entry
    res["worst_uniaxial_error"] = max(res["paths"][p]["worst_error"] for p in UNIAXIAL)
    return res


# --------------------------------------------------------------------------------------------------
# Speed
# --------------------------------------------------------------------------------------------------


class AssemblyBench:
    """Box mesh, uniaxial strain 0.8 ε_t, and the elastic baseline Jacobian, shared by all rules."""

    def __init__(self, nodes: int, params, fresh_compile: bool):
        import ufl
        from dolfinx import fem
        from mpi4py import MPI

        from meshes.box import box_mesh
        from rockfrac_fx import compat
        from rockfrac_fx.form_matrix import FormMatrix
        from rockfrac_fx.materials import elastic
        from rockfrac_fx.scene import CELL_QUADRATURE

        self.params = params
        self.fresh_compile = fresh_compile
        self.domain = box_mesh(MPI.COMM_WORLD, (1.0, 1.0, 1.0), (nodes, nodes, nodes))
        self.cells = compat.owned_cells(self.domain)
        self.space = compat.vector_space(self.domain)
        self.u = fem.Function(self.space)
        e0 = 0.8 * params.eps_t
        self.u.interpolate(lambda x: np.vstack([e0 * x[0], 0.0 * x[1], 0.0 * x[2]]))
        self.eps = elastic.strain(self.u)
        self.v = ufl.TestFunction(self.space)
        self.du = ufl.TrialFunction(self.space)
        self.dx = ufl.Measure("dx", domain=self.domain, metadata=CELL_QUADRATURE)
        E, nu = fem.Constant(self.domain, params.E), fem.Constant(self.domain, params.nu)
        sigma = elastic.stress(self.eps, E, nu)
        self.elastic, self.elastic_compile = self._compile(sigma)
        self.A_el = FormMatrix(self.elastic, [])

    def _jacobian(self, sigma):
        import ufl

        from rockfrac_fx.materials.elastic import strain

        F = ufl.inner(sigma, strain(self.v)) * self.dx
        return ufl.derivative(F, self.u, self.du)

    def _compile(self, sigma):
        from rockfrac_fx import compat

        J = self._jacobian(sigma)
        if not self.fresh_compile:
            t = time.perf_counter()
            a = compat.form(J)
            return a, {"seconds": time.perf_counter() - t, "cache": "warm (default cache dir)"}
        tmp = tempfile.mkdtemp(prefix="rockfrac-bench-jit-")
        try:
            t = time.perf_counter()
            a = compat.form_with_jit_options(J, {"cache_dir": tmp})
            seconds = time.perf_counter() - t
            c_bytes = sum(p.stat().st_size for p in Path(tmp).rglob("*.c"))
        finally:
            shutil.rmtree(tmp, ignore_errors=True)  # the compiled module stays loaded
        return a, {"seconds": seconds, "cache": "fresh (empty cache dir)", "c_source_bytes": c_bytes}

    def _time(self, A, a) -> tuple[float, float]:
        """(CPU seconds of this process, wall seconds) of one assembly of `a` into the FormMatrix A."""
        c, t = time.process_time(), time.perf_counter()
        A.assemble(a)
        return time.process_time() - c, time.perf_counter() - t

    def run(self, rule, repeats: int) -> dict:
        """Compile and time the VMIB Jacobian of `rule`.

        The quoted times are CPU times of this (single-threaded) process: on a shared machine the wall
        time also counts the time slices given to other processes. Wall times are kept alongside.
        """
        from rockfrac_fx.form_matrix import FormMatrix
        from rockfrac_fx.materials.vmib import VMIB

        t = time.perf_counter()
        law = VMIB(self.params, rule, irreversible=True)
        material = law.build(self.domain, self.eps)
        material.hooks.commit()  # κ_max = the stretches of the current strain, as after a converged step
        sigma = material.stress
        build = time.perf_counter() - t
        a, comp = self._compile(sigma)
        t = time.perf_counter()
        A = FormMatrix(a, [])
        create = time.perf_counter() - t
        first = self._time(A, a)[1]
        self._time(self.A_el, self.elastic)  # warm-up
        vm, el = [], []
        for _ in range(repeats):  # interleaved, so that drifts of the machine hit both alike
            el.append(self._time(self.A_el, self.elastic))
            vm.append(self._time(A, a))
        norm = A.mat.norm()
        A.destroy()
        if not math.isfinite(norm):
            raise RuntimeError(f"{rule.name}: the assembled VMIB Jacobian is not finite")
        m = rule.num_directions
        vm_cpu, vm_wall = (np.array(v) for v in zip(*vm, strict=True))
        el_cpu, el_wall = (np.array(v) for v in zip(*el, strict=True))
        t_vm, t_el = float(np.median(vm_cpu)), float(np.median(el_cpu))
        return {"cells": self.cells, "history_and_law_build_s": build, "compile": comp,
                "create_matrix_s": create, "first_assembly_wall_s": first, "timer": "CPU (process_time)",
                "assembly_s": vm_cpu.tolist(), "elastic_s": el_cpu.tolist(),
                "assembly_wall_s": vm_wall.tolist(), "elastic_wall_s": el_wall.tolist(),
                "median_s": t_vm, "min_s": float(vm_cpu.min()), "elastic_median_s": t_el,
                "elastic_min_s": float(el_cpu.min()), "wall_median_s": float(np.median(vm_wall)),
                "elastic_wall_median_s": float(np.median(el_wall)),
                # the ratio quoted: median over the interleaved (elastic, VMIB) pairs -- robust to drifts
                "ratio_to_elastic": float(np.median(vm_cpu / el_cpu)),
                "ratio_of_medians": t_vm / t_el, "ratio_of_minima": float(vm_cpu.min() / el_cpu.min()),
                "wall_ratio_to_elastic": float(np.median(vm_wall / el_wall)),
                "ns_per_cell_direction": t_vm / (self.cells * m) * 1e9,
                "net_ns_per_cell_direction": (t_vm - t_el) / (self.cells * m) * 1e9,
                "matrix_norm": norm}


# --------------------------------------------------------------------------------------------------
# Reports
# --------------------------------------------------------------------------------------------------


def machine_info() -> dict:
    import basix
    import dolfinx
    import ffcx
    import ufl
    from dolfinx import jit
    from petsc4py import PETSc

    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    gcc = ""
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        gcc = subprocess.run(["gcc", "--version"], capture_output=True, text=True, timeout=10).stdout
        gcc = gcc.splitlines()[0] if gcc else ""
    opts = jit.get_options()
    return {"load_average": list(os.getloadavg()), "cpu": cpu, "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(), "dolfinx": dolfinx.__version__, "ffcx": ffcx.__version__,
            "ufl": ufl.__version__, "basix": basix.__version__, "numpy": np.__version__,
            "petsc": ".".join(str(v) for v in PETSc.Sys.getVersion()), "gcc": gcc,
            "jit_compile_args": list(opts.get("cffi_extra_compile_args") or [])}


def _shown(path: Path) -> str:
    path = Path(path).resolve()
    return str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path)


def _pct(x: float) -> str:
    return f"{100 * x:+.3g} %" if abs(x) >= 5e-7 else f"{100 * x:+.1e} %"


def _apct(x: float) -> str:
    return f"{100 * x:.2g} %" if abs(x) >= 5e-7 else f"{100 * x:.1e} %"


def cost(r: dict) -> float:
    return r["speed"]["ratio_to_elastic"]


def worst(r: dict) -> float:
    return r["accuracy"]["worst_uniaxial_error"]


# Costs closer than this are not told apart by timings on a shared 2-core machine.
COST_TIE = 1.15


def cheapest_below(rows: list[dict], threshold: float):
    """The cheapest rule whose worst uniaxial error is below threshold; among the rules costing within
    COST_TIE of it, the most accurate."""
    ok = [r for r in rows if worst(r) < threshold]
    if not ok:
        return None
    c = min(cost(r) for r in ok)
    return min((r for r in ok if cost(r) <= COST_TIE * c), key=worst)


def _default_rule() -> str | None:
    try:
        from rockfrac_fx.point import parser

        return parser().get_default("rule")
    except Exception:  # noqa: BLE001 -- the report must not fail on this
        return None


def recommendations(rows: list[dict]) -> list[str]:
    """The recommendation text, every claim computed from the measured rows."""
    by = {r["name"]: r for r in rows}
    L = []
    front = pareto(rows)
    L.append("Cost and accuracy trade only along the Pareto front (no other rule is both cheaper and more "
             "accurate in the worst uniaxial error): "
             + ", ".join(f"{r['name']} ({cost(r):.3g}× elastic, {_apct(worst(r))})" for r in front) + ".")
    L.append("")
    for thr in (0.05, 0.01, 0.002, 0.0005):
        best = cheapest_below(rows, thr)
        if best is None:
            L.append(f"- worst uniaxial peak error below {_apct(thr)}: no benchmarked rule reaches it.")
            continue
        sp = best["speed"]
        L.append(f"- worst uniaxial peak error below {_apct(thr)}: **{best['name']}** "
                 f"({best['directions']} directions, {cost(best):.3g}× the elastic assembly, "
                 f"form compile {sp['compile']['seconds']:.0f} s).")
    L.append(f"  (Rules costing within {round(100 * (COST_TIE - 1))} % of each other count as equally "
             "cheap: the timing noise here; the more accurate one is named.)")
    default = _default_rule()
    if default in by:
        r = by[default]
        a = r["accuracy"]["paths"]
        L.append(f"- The default rule, {default} (`--rule` of `rockfrac_fx.point`), is off by "
                 f"{_apct(worst(r))} at worst in the uniaxial peaks (anisotropy "
                 f"{_apct(a['uniaxial-stress']['anisotropy'])} in uniaxial stress) for "
                 f"{cost(r):.3g}× the elastic assembly: fine wherever a strength error of that size is "
                 "acceptable (crack patterns, qualitative load-displacement curves); take a rule from the "
                 "list above when peak loads are compared more closely.")
    low = [r for r in rows if r["degree"] < 4]
    if low:
        L.append("- Rules below degree 4 (" + ", ".join(r["name"] for r in low) + ") do not even reproduce "
                 "the isotropic elastic tensor in the linear limit (docs/design.md §3); use them only for "
                 "debugging.")
    fixed = [r for r in rows if not r["name"].startswith("product-")]
    for r in (r for r in rows if r["name"].startswith("product-")):
        peers = [f for f in fixed if f["degree"] == r["degree"]]
        if not peers:
            continue
        peer = min(peers, key=cost)
        L.append(f"- {r['name']} (degree {r['degree']}, {r['directions']} directions): "
                 f"{cost(r) / cost(peer):.2g}× the cost of {peer['name']} (same degree, "
                 f"{peer['directions']} directions), worst error {_apct(worst(r))} vs {_apct(worst(peer))}"
                 + (" — not on the Pareto front." if r not in front else "."))
    pairs = []
    for r in (r for r in rows if r["name"].startswith("product-")):
        peers = [f for f in fixed if f["degree"] == r["degree"]]
        if peers:
            pairs.append((r, min(peers, key=cost)))
    if pairs:
        ns = [r["speed"]["ns_per_cell_direction"] / p["speed"]["ns_per_cell_direction"] for r, p in pairs]
        dearer = (" and, with fewer zero coordinates to fold away, a dearer kernel per direction "
                  f"({min(ns):.2g}–{max(ns):.2g}× the ns / cell-direction)") if min(ns) > 1.0 else ""
        L.append(f"  Product rules need more directions for a given degree{dearer}: keep them as references.")
    err_x = {r["name"]: max(abs(r["accuracy"]["paths"][p]["error"]) for p in UNIAXIAL) for r in rows}
    under = max(rows, key=lambda r: worst(r) / max(err_x[r["name"]], 1e-300))
    L.append(f"- Judge a rule by its worst direction, not by loading along x: the error along x understates "
             f"the worst one by up to ×{worst(under) / err_x[under['name']]:.2g} ({under['name']}).")
    good = [r for r in rows if r["degree"] >= 9]
    if good:
        sh = min(good, key=lambda r: abs(r["accuracy"]["paths"]["shear"]["error"]))
        ratio = float(np.median([abs(r["accuracy"]["paths"]["uniaxial-stress"]["error"])
                                 / max(abs(r["accuracy"]["paths"]["uniaxial-strain"]["error"]), 1e-300)
                                 for r in good]))
        L.append(f"- Shear is the weak spot: no rule of degree ≥ 9 gets the shear peak better than "
                 f"{_apct(abs(sh['accuracy']['paths']['shear']['error']))} ({sh['name']}), and the shear "
                 "error does not fall steadily with the degree (the integrand jumps where ε_n changes sign, "
                 "see below). Uniaxial stress is also harder than uniaxial strain (median ratio of the "
                 f"errors ×{ratio:.2g} over the rules of degree ≥ 9) for the same reason. Mode II results "
                 "carry this rule error whatever the mesh.")
    comp = sorted((r for r in fixed if r["directions"] >= 10), key=lambda r: r["directions"])
    if len(comp) >= 3:
        m = np.log([r["directions"] for r in comp])
        t = np.log([r["speed"]["compile"]["seconds"] for r in comp])
        slope = float(np.polyfit(m, t, 1)[0])
        pl = max(rows, key=lambda r: r["accuracy"]["point_law_build_s"])
        pl_s = pl["accuracy"]["point_law_build_s"]
        L.append(f"- The Jacobian's form compile grows like (directions)^{slope:.2g} over the fixed rules "
                 f"with ≥ 10 directions: "
                 + ", ".join(f"{r['name']} {r['speed']['compile']['seconds']:.0f} s" for r in comp[-3:])
                 + ". The material-point law (σ, tangent, history update) compiles separately, into the "
                 f"default JIT cache (this run: at most {pl_s:.1f} s, {pl['name']}"
                 + ("; all were cached" if pl_s < 2.0 else "") + "). Both are paid once per rule and "
                 "machine while the JIT cache is kept.")
    return L


def pareto(rows: list[dict]) -> list[dict]:
    front = []
    for r in sorted(rows, key=cost):
        if not front or worst(r) < worst(front[-1]):
            front.append(r)
    return front


def write_markdown(res: dict, path: Path, png_name: str, json_path: Path) -> None:
    rows = res["rules"]
    refs = res["references"]
    cfg = res["config"]
    mach = res["machine"]
    L = []
    L.append("# Sphere rules: the speed/accuracy trade, measured")
    L.append("")
    L.append(f"Written by `bench/sphere_rules.py` ({'--quick' if cfg['quick'] else 'full run'}) on "
             f"{res['date'][:10]}; every number is in `{_shown(json_path)}`. Machine: "
             f"{mach['cpu'] or 'unknown CPU'} ({mach['cpu_count']} cores), DOLFINx {mach['dolfinx']}, "
             f"JIT flags `{' '.join(mach['jit_compile_args'])}`. "
             f"Total run time {res['runtime_s'] / 60:.1f} min.")
    L.append("")
    par = res["parameters"]
    L.append(f"VMIB parameters: the defaults of `VMIBParameters` (E = {par['E']:.3g} Pa, ν = {par['nu']}, "
             f"ε_t = {par['eps_t']:.3g}, ε_c = {par['eps_c']:.3g}, c = {par['c']}, n = {par['n']}, "
             f"f_min = {par.get('f_min', 0.0):g}).")
    L.append("")
    L.append("| rule | directions stored | degree | peak error, uniaxial strain "
             "| peak error, uniaxial stress | peak error, shear | anisotropy (strain / stress) "
             "| worst uniaxial error | assembly [s] "
             "| ratio to elastic | ns / cell-direction | form compile [s] |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        a, s = r["accuracy"]["paths"], r["speed"]
        L.append(f"| {r['name']} | {r['directions']} | {r['degree']} "
                 f"| {_pct(a['uniaxial-strain']['error'])} | {_pct(a['uniaxial-stress']['error'])} "
                 f"| {_pct(a['shear']['error'])} | {_apct(a['uniaxial-strain']['anisotropy'])} / "
                 f"{_apct(a['uniaxial-stress']['anisotropy'])} "
                 f"| {_apct(r['accuracy']['worst_uniaxial_error'])} | {s['median_s']:.3g} "
                 f"| {s['ratio_to_elastic']:.3g} | {s['ns_per_cell_direction']:.0f} "
                 f"| {s['compile']['seconds']:.1f} |")
    el = rows[0]["speed"]
    L.append("")
    L.append(f"Errors are signed, relative to the reference peak, loading along x; *anisotropy* is "
             f"(max − min)/reference of the uniaxial peak over the loading directions "
             f"{', '.join(f'{k} = {DIRECTIONS[k]}' for k in cfg['directions'])} (normalised); "
             f"*worst uniaxial error* is the largest |error| over both uniaxial paths and all "
             f"those directions. Assembly: median of {cfg['repeats']} assemblies of the VMIB Jacobian on a "
             f"{cfg['nodes']}³-node box ({el['cells']:,} tetrahedra, one quadrature point per cell, uniaxial "
             f"strain 0.8 ε_t, irreversible history), timed interleaved with the linear elastic Jacobian on "
             f"the same mesh (median {np.median([r['speed']['elastic_median_s'] for r in rows]):.3g} s; "
             f"*ratio to elastic* is the median of the ratios of the interleaved pairs); "
             f"ns / cell-direction = assembly time / (cells × directions stored). Assembly times are CPU "
             f"times of the process (`time.process_time`; the machine is shared, wall times are in the "
             f"JSON). Form compile (wall time): "
             f"{rows[0]['speed']['compile']['cache']}, FFCx + gcc, first time.")
    L.append("")
    L.append(f"![error vs cost]({png_name})")
    L.append("")

    L.append("## Which rule to use when")
    L.append("")
    L.extend(recommendations(rows))
    L.append("")

    # method and checks
    L.append("## How it was measured, and how far to trust it")
    L.append("")
    for p in PATHS:
        ref = refs[p]
        lv = ", ".join(f"{x['rule']} ({x['directions']} directions): {x['peak']['stress']:.10g} Pa"
                       for x in ref["levels"])
        extra = (f"; its own anisotropy over {len(ref['directions'])} directions is "
                 f"{ref['anisotropy']:.1e}" if "anisotropy" in ref else "")
        L.append(f"- Reference, {p}: {lv} — converged to {ref['convergence']:.1e} (relative){extra}.")
    disc = max(r["accuracy"]["paths"][p]["numpy_twin_discrepancy"] for r in rows for p in PATHS)
    refin = max(r["accuracy"]["paths"][p]["refinement"] for r in rows for p in PATHS)
    ratio = max(r["accuracy"]["paths"][p]["refinement"] / max(abs(r["accuracy"]["paths"][p]["error"]), 1e-300)
                for r in rows for p in PATHS)
    L.append(f"- The references are evaluated by a NumPy transcription of the VMIB stress (`NumpyVMIB` in "
             f"the script): no UFL form with thousands of directions compiles in reasonable time. On every "
             f"benchmarked rule and path it reproduces the peak of the compiled UFL law to {disc:.1e}.")
    L.append(f"- Peaks come from `rockfrac_fx.point.drive` with strain increments of "
             f"{', '.join(f'{PATH_STEP[p]} ε_t ({p})' for p in PATHS)}, the first local maximum refined by "
             f"the parabola through its three samples; "
             f"halving the increment changes a peak by at most {refin:.1e} (relative), at most "
             f"{ratio:.1e} of that rule's own error.")
    L.append(f"- Shear: VMIB with ε_c = 10 ε_t hardly softens in pure shear: the shear stress reaches a "
             f"shallow first peak ({refs['shear']['peak_stress'] / 1e6:.4g} MPa at γ_xy = "
             f"{refs['shear']['peak_strain'] / res['parameters']['eps_t']:.2f} ε_t), dips by a few tenths "
             "of a per cent and then rises for good as the compressed bonds, whose strain scale is ε_c, "
             "take the load. The shear column is the error of that first peak; its position moves a lot "
             "between rules because the peak is so flat.")
    L.append("- Shear: the integrand of the shear path jumps where ε_n changes sign (ε_b switches from ε_t "
             "to ε_c, paper eq. 2 as written), i.e. on the planes x = 0 and y = 0. A plain product rule "
             "converges only like 1/n there (measured while building this benchmark: product-48x96 is 0.42 % "
             "low, product-128x256 still 0.16 %), so the shear reference is a product rule split at those "
             "planes (Gauss-Legendre in φ per quadrant). The octahedral rules put many directions exactly on "
             "those planes, where `ge(ε_n, 0)` picks ε_t: their shear errors are larger than their degree "
             "suggests and depend on how the shear plane sits in the rule.")
    L.append("- Uniaxial stress: the lateral contraction makes ε_n change sign on a cone around the load "
             "axis, so this integrand also jumps (a little: the bond shear strain is small on that cone): "
             "that limits both the reference convergence and the benefit of high degree.")
    load = mach.get("load_average")
    busy = (f" (1-min load average {mach.get('load_average_at_start', load)[0]:.1f} at the start and "
            f"{load[0]:.1f} at the end of this run)") if load else ""
    L.append(f"- Timings are medians on a {mach['cpu_count']}-core machine shared with other work{busy}; "
             "the ratio to the elastic assembly, timed interleaved, is the number to compare across "
             "machines. `net ns / cell-direction` (VMIB minus elastic time) is in the JSON.")
    if cfg.get("notes"):
        L.extend(f"- {n}" for n in cfg["notes"])
    L.append("")
    path.write_text("\n".join(L) + "\n")


def write_png(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = res["rules"]
    fig, ax = plt.subplots(figsize=(8.5, 6.0), dpi=120)
    x = np.array([r["speed"]["ratio_to_elastic"] for r in rows])
    def err(path):
        return lambda r: abs(r["accuracy"]["paths"][path]["error"])

    series = [
        ("worst uniaxial (both paths, all directions)", lambda r: r["accuracy"]["worst_uniaxial_error"], "o",
         "C3"),
        ("uniaxial strain along x", err("uniaxial-strain"), "s", "C0"),
        ("uniaxial stress along x", err("uniaxial-stress"), "^", "C2"),
        ("shear xy (first peak)", err("shear"), "x", "0.5"),
    ]
    floor = 1e-9
    for label, f, marker, color in series:
        y = np.maximum([f(r) for r in rows], floor)
        ax.loglog(x, y, marker, color=color, label=label, ms=6 if marker != "o" else 8,
                  mfc="none" if marker in "s^" else color)
    # labels: the first of a few offsets whose text box overlaps no label placed before
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = []
    candidates = [((7, 2), "left"), ((7, -10), "left"), ((-7, 2), "right"), ((-7, -10), "right"),
                  ((7, 12), "left"), ((-7, 12), "right"), ((7, -20), "left")]
    for r in sorted(rows, key=cost):
        xy = (cost(r), max(worst(r), floor))
        for offset, ha in candidates:
            text = ax.annotate(r["name"], xy, fontsize=7, xytext=offset, textcoords="offset points", ha=ha)
            box = text.get_window_extent(renderer).expanded(1.05, 1.1)
            if not any(box.overlaps(b) for b in boxes):
                break
            text.remove()
        else:
            text = ax.annotate(r["name"], xy, fontsize=7, xytext=candidates[0][0], textcoords="offset points")
            box = text.get_window_extent(renderer)
        boxes.append(box)
    front = pareto(rows)
    ax.loglog([cost(r) for r in front], [max(worst(r), floor) for r in front], "-", color="C3", lw=0.8,
              alpha=0.6, label="Pareto front (worst uniaxial)")
    ax.set_xlabel("Jacobian assembly time / linear elastic assembly time (same mesh, same run)")
    ax.set_ylabel("|relative error of the peak stress|")
    el = rows[0]["speed"]
    ax.set_title(f"VMIB sphere rules: peak-stress error vs assembly cost ({el['cells']:,} tets)", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ticks = [t for t in (1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 30) if min(x) / 1.1 <= t <= max(x) * 1.1]
    ax.set_xticks(ticks)
    ax.set_xticklabels([f"{t:g}" for t in ticks])
    ax.minorticks_off()
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------------------------------


def parse(argv):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 3 small rules, small mesh, small references")
    p.add_argument("--nodes", type=int, default=None, help="box nodes per side (default 16; --quick: 6)")
    p.add_argument("--repeats", type=int, default=None, help="timed assemblies per rule (>= 5; default 15)")
    p.add_argument("--rules", default=None, help="comma-separated rule names (default: all + products)")
    p.add_argument("--warm-cache", action="store_true",
                   help="compile forms into the default JIT cache (compile time then reads 'warm')")
    p.add_argument("--out-dir", default=None,
                   help="write sphere_rules.json/.md/.png here (default: bench/results and docs; "
                        "--quick: bench/results/quick)")
    p.add_argument("--report", default=None, metavar="JSON",
                   help="only rewrite the .md and .png from an existing results JSON (no measurement)")
    args = p.parse_args(argv)
    if args.nodes is None:
        args.nodes = 6 if args.quick else 16
    if args.repeats is None:
        args.repeats = 5 if args.quick else 15
    if args.repeats < 5:
        p.error("--repeats must be >= 5")
    if args.nodes < 2:
        p.error("--nodes must be >= 2")
    return args


def main(argv=None) -> int:
    from mpi4py import MPI

    from rockfrac_fx.materials.vmib import VMIBParameters
    from rockfrac_fx.sphere import get_rule, rule_names

    args = parse(argv)
    if MPI.COMM_WORLD.size > 1:
        print("bench/sphere_rules.py is a serial benchmark: run it without mpirun", file=sys.stderr)
        return 2
    t_start = time.perf_counter()
    load_start = list(os.getloadavg())
    if args.rules:
        names = [s.strip() for s in args.rules.split(",") if s.strip()]
    elif args.quick:
        names = list(QUICK_RULES)
    else:
        names = (FULL_RULES or rule_names()) + FULL_PRODUCTS
    for n in names:
        get_rule(n)  # fail early on a bad name
    if args.quick:
        cfg = SimpleNamespace(ref_uniaxial=["product-12x24", "product-16x32"],
                              ref_shear=["split-product-48x96", "split-product-64x128"],
                              directions=list(QUICK_DIRECTIONS),
                              ref_iso_directions={"uniaxial-strain": ["xyz"], "uniaxial-stress": []})
    else:
        cfg = SimpleNamespace(ref_uniaxial=["product-48x96", "product-64x128", "product-96x192"],
                              ref_shear=["split-product-64x128", "split-product-96x192"],
                              directions=list(DIRECTIONS),
                              ref_iso_directions={"uniaxial-strain": [d for d in DIRECTIONS if d != "x"],
                                                  "uniaxial-stress": ["xyz", "123"]})
    out_dir = Path(args.out_dir) if args.out_dir else (REPO / "bench/results/quick" if args.quick else None)
    if out_dir is None:
        json_path = REPO / "bench/results/sphere_rules.json"
        md_path, png_path = REPO / "docs/sphere_rules.md", REPO / "docs/sphere_rules.png"
    else:
        json_path, md_path, png_path = (out_dir / "sphere_rules.json", out_dir / "sphere_rules.md",
                                        out_dir / "sphere_rules.png")
    for p in (json_path, md_path, png_path):
        p.parent.mkdir(parents=True, exist_ok=True)
    if args.report:
        res = json.loads(Path(args.report).read_text())
        write_markdown(res, md_path, png_path.name, Path(args.report))
        write_png(res, png_path)
        print(f"wrote {md_path}, {png_path} from {args.report}")
        return 0

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

    params = VMIBParameters()
    log(f"rules: {', '.join(names)}")
    log("references (NumPy transcription of the VMIB law)")
    refs = references(cfg, params, log)

    log(f"assembly mesh: box {args.nodes}^3 nodes")
    bench = AssemblyBench(args.nodes, params, fresh_compile=not args.warm_cache)
    log(f"  {bench.cells} cells; elastic form compile {bench.elastic_compile['seconds']:.2f} s")
    rows = []
    for name in names:
        rule = get_rule(name)
        acc = accuracy(name, cfg, params, refs, log)
        a = acc["paths"]
        log(f"{name:14s} m={rule.num_directions:3d} deg={rule.degree:2d} point-law build "
            f"{acc['point_law_build_s']:.1f} s; errors strain {a['uniaxial-strain']['error']:+.2e} "
            f"stress {a['uniaxial-stress']['error']:+.2e} shear {a['shear']['error']:+.2e}; anisotropy "
            f"{a['uniaxial-strain']['anisotropy']:.1e} / {a['uniaxial-stress']['anisotropy']:.1e}")
        sp = bench.run(rule, args.repeats)
        log(f"{'':14s} compile {sp['compile']['seconds']:.1f} s, assembly {sp['median_s']:.4f} s "
            f"(elastic {sp['elastic_median_s']:.4f} s, ratio {sp['ratio_to_elastic']:.2f}), "
            f"{sp['ns_per_cell_direction']:.0f} ns/cell-direction")
        rows.append({"name": name, "directions": rule.num_directions, "degree": rule.degree,
                     "source": rule.source, "accuracy": acc, "speed": sp})

    res = {
        "benchmark": "sphere_rules",
        "date": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
        "machine": machine_info(),
        "parameters": {k: getattr(params, k) for k in ("E", "nu", "eps_t", "eps_c", "c", "n", "f_min")
                       if hasattr(params, k)},
        "config": {"quick": args.quick, "nodes": args.nodes, "repeats": args.repeats,
                   "fresh_compile": not args.warm_cache, "directions": cfg.directions,
                   "direction_vectors": {d: DIRECTIONS[d] for d in cfg.directions},
                   "path_first_range_eps_t": PATH_RANGE, "path_step_eps_t": PATH_STEP,
                   "reference_uniaxial": cfg.ref_uniaxial, "reference_shear": cfg.ref_shear,
                   "assembly_strain": "uniaxial, eps_xx = 0.8 eps_t", "quadrature_degree": 1},
        "references": refs,
        "elastic_compile": bench.elastic_compile,
        "rules": rows,
    }
    res["runtime_s"] = time.perf_counter() - t_start
    res["machine"]["load_average_at_start"] = load_start
    json_path.write_text(json.dumps(res, indent=1) + "\n")
    write_markdown(res, md_path, png_path.name, json_path)
    write_png(res, png_path)
    log(f"wrote {json_path}, {md_path}, {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
