"""Verification: a VMIB bar with a weak layer pulled in uniaxial strain, whose response snaps back.

Scene: a bar of length L = 1 m along z and section A = 0.1 × 0.1 m, meshed by 2 × 2 × (N + 1) nodes
(5 tets per grid cell, one cell across the section), every lateral displacement held (the lateral
faces are the whole mesh: uniaxial strain), the bottom held in z and the top pulled along z. The
middle cell layer, of height h = L/N, is weaker: its bond strain scales ε_t, ε_c are `--weak-factor`
× the paper's (Table 1 rock otherwise). Past the layer's peak its bonds soften while the rest unloads
along its secant, so the top displacement u = h ε_w + (L − h) ε_r(σ) falls as the layer opens: the
response snaps back whenever the elastic rest is long enough (for a scalar bond law f = exp(−c κⁿ),
L/h > 1 + e^((n+1)/n)/n = 1.87 for n = 4; the default N = 10 snaps back strongly). Displacement
control cannot follow it; dissipation control (the default) traces the whole branch to separation.

The closed form the tests hold it to comes from the material-point driver, not from this scene
(docs/path_following.md): the layer follows the uniaxial-strain curve σ(ε_w) of its law, the rest the
same σ on its own loading branch, then on its secant.

    bin/fx python3 cases/weak_layer_bar.py --out results/weak_layer_bar
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, replace

import numpy as np
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx.case import (
    Curve,
    add_assembly_argument,
    add_band_onset_argument,
    add_path_arguments,
    case_parser,
    run_case,
)
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.vmib import VMIB, VMIBParameters, crack_band_stretch, peak_stretch
from rockfrac_fx.point import drive, vmib_point
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.validate import check_finite_range, check_int_range, run_cli

L, SIDE = 1.0, 0.1
MAX_LAYERS = 200
MAX_STRAIN = 50.0


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/weak_layer_bar", steps=50, rule="lebedev-14")
    checked(p, "--layers", type=int, default=10, check=lambda v: check_int_range("layers", v, 3, MAX_LAYERS),
            help=f"cell layers N along the bar (the weak one is the middle one, h = L/N), in "
                 f"[3, {MAX_LAYERS}]")
    checked(p, "--weak-factor", type=float, default=0.9,
            check=lambda v: check_finite_range("weak-factor", v, low=0.0, high=1.0, low_open=True,
                                               high_open=True),
            help="the weak layer's ε_t and ε_c over the rest's, in (0, 1)")
    checked(p, "--max-strain", type=float, default=3.0,
            check=lambda v: check_finite_range("max-strain", v, low=0.0, high=MAX_STRAIN, low_open=True),
            help=f"final mean strain in units of ε_t, in (0, {MAX_STRAIN:g}]")
    p.add_argument("--fracture-energy", type=float, default=None,
                   help="crack band: G_f [J/m²], > 0 (docs/design.md §3); default: off, the paper's law")
    add_band_onset_argument(p)
    add_path_arguments(p)
    add_assembly_argument(p)
    return p


def weak_parameters(args: argparse.Namespace) -> VMIBParameters:
    """The weak layer's law: the paper's rock with ε_t and ε_c scaled by --weak-factor."""
    p = VMIBParameters()
    return replace(p, eps_t=args.weak_factor * p.eps_t, eps_c=args.weak_factor * p.eps_c)


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    n = args.layers
    h = L / n
    k = n // 2
    # VMIB checks its options before the mesh is built
    law = VMIB(VMIBParameters(), get_rule(args.rule), max_new_broken=args.max_new_broken,
               weak_zone=lambda x: (x[2] > k * h) & (x[2] < (k + 1) * h), weak_factor=args.weak_factor,
               fracture_energy=args.fracture_energy, band_onset=args.band_onset, assembly=args.vmib_assembly)
    domain = box_mesh(comm, (SIDE, SIDE, L), (2, 2, n + 1))
    lateral = [Fixed(Face(f"{axis}{end}"), (i,)) for i, axis in enumerate("xy") for end in ("min", "max")]
    total = args.max_strain * VMIBParameters().eps_t * L
    return Scene(domain, law, fixed=[*lateral, Fixed(Face("zmin"), (2,))],
                 driven=[Displacement(Face("zmax"), 2, total)], solver_options=solver_options(args),
                 name="weak_layer_bar")


@dataclass(frozen=True)
class Reference:
    """The bar's response from the material-point driver, along the weak layer's strain ε_w: top
    displacement u [m], axial force F [N] and the energy dissipated D [J] at each point."""

    u: np.ndarray
    force: np.ndarray
    dissipation: np.ndarray
    rest_dissipation: float    # [J] what the elastic rest dissipates before the layer peaks (and after)

    def distance(self, u: float, force: float) -> float:
        """Distance of (u, force) to the curve (the polyline through its samples), in units of the peak's
        displacement and force."""
        k = int(np.argmax(self.force))
        x, y = self.u / self.u[k], self.force / self.force[k]
        px, py = u / self.u[k], force / self.force[k]
        dx, dy = np.diff(x), np.diff(y)
        along = ((px - x[:-1]) * dx + (py - y[:-1]) * dy) / np.maximum(dx * dx + dy * dy, 1e-300)
        t = np.clip(along, 0.0, 1.0)
        return float(np.hypot(x[:-1] + t * dx - px, y[:-1] + t * dy - py).min())

    def dissipation_at(self, force: float) -> float:
        """D at the post-peak point of the curve where the force is `force`."""
        k = int(np.argmax(self.force))
        return float(np.interp(-force, -self.force[k:], self.dissipation[k:]))


def _strain_curve(params: VMIBParameters, args: argparse.Namespace, max_strain: float, points: int):
    """The uniaxial-strain curve of the point law; with a crack band that of a cell h thick along z:
    in uniaxial strain along z every cell of the bar opens along z, and each is one layer thick."""
    band = args.fracture_energy is not None
    law = vmib_point(params, args.rule, fracture_energy=args.fracture_energy,
                     element_size=L / args.layers if band else None, band_onset=args.band_onset)
    out = drive(law, "uniaxial-strain", max_strain, points)
    return np.array(out["strain"]), np.array(out["stress"])


def separation_strain(params: VMIBParameters, args: argparse.Namespace) -> float:
    """A strain past the weak layer's full separation, in units of ε_t: 8 ε_t for the paper's law; with
    a crack band the bonds' stretched branch reaches there β times further past its onset κ_m, where
    c n κ_mⁿ = m (`band_integrity`)."""
    if args.fracture_energy is None:
        return 8.0
    beta = float(crack_band_stretch(args.fracture_energy, L / args.layers, params.E, params.nu, params.eps_t,
                                    params.c, params.n, args.band_onset))
    kappa_m = peak_stretch(params.c, params.n) * args.band_onset ** (1 / params.n)
    return kappa_m + max(beta, 1.0) * (8.0 - kappa_m)


def _dissipated(strain: np.ndarray, stress: np.ndarray) -> np.ndarray:
    """∫σ dε − ½ σ ε along a monotonic path: the energy density a secant-unloading law dissipated."""
    work = np.concatenate([[0.0], np.cumsum(0.5 * (stress[1:] + stress[:-1]) * np.diff(strain))])
    return work - 0.5 * stress * strain


def reference(args: argparse.Namespace, points: int = 4000) -> Reference:
    """The scene's closed form: the weak layer on its uniaxial-strain curve σ(ε_w) (to 8 ε_t: past
    full separation), the rest at the same σ on its loading branch up to the layer's peak σ_max, then
    on the secant from there: ε_r = ε_r(σ_max) σ/σ_max. u = h ε_w + (L − h) ε_r, F = A σ, and
    D = A (h D_w(ε_w) + (L − h) D_r(ε_r,max)): the rest dissipates too, before the layer peaks. With the
    crack band's onset past the bonds' peaks (docs/design.md §3) the layer's curve peaks, dips and rises
    once more before its highest peak; the rest, below its own peak there, is kept on its loading
    branch through the dip instead of its secant."""
    p, h, area, weak = VMIBParameters(), L / args.layers, SIDE**2, weak_parameters(args)
    ew, sw = _strain_curve(weak, args, separation_strain(weak, args) * p.eps_t, points)
    er, sr = _strain_curve(p, args, 1.5 * p.eps_t, points)
    k, kr = int(np.argmax(sw)), int(np.argmax(sr))
    if not sr[kr] > sw[k]:
        raise ValueError("the weak layer must peak below the rest")
    loading = np.interp(sw[: k + 1], sr[: kr + 1], er[: kr + 1])
    peak_strain = loading[-1]
    eps_r = np.concatenate([loading, peak_strain * sw[k + 1:] / sw[k]])
    rest_dissipation = np.interp(peak_strain, er, _dissipated(er, sr))
    rest = np.concatenate([np.interp(loading, er, _dissipated(er, sr)), np.full(len(sw) - k - 1,
                                                                               rest_dissipation)])
    return Reference(u=h * ew + (L - h) * eps_r, force=area * sw,
                     dissipation=area * (h * _dissipated(ew, sw) + (L - h) * rest),
                     rest_dissipation=area * (L - h) * rest_dissipation)


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    return run_case(build(args), args, title="VMIB bar with a weak layer (uniaxial strain)",
                    curve=Curve(xlabel="top displacement [mm]", ylabel="axial force [kN]"),
                    parameters={"length": L, "section": SIDE**2, "weak_layer_height": L / args.layers})


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
