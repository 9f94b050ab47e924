"""Uniaxial compression of a heterogeneous rock cylinder: damage + element partition + Weibull (paper §5).

Scene (paper Table 2, Figs. 15–16): a cylinder H = 2 m, r = 0.5 m (axis z, base at z = 0; default mesh
57,181 tets, the paper's has 57,153), isotropic scalar damage (docs/design.md §5) with per-cell Weibull fields
(paper eq. 12, m = 1): Young's modulus of mean 73.5 GPa and shape a = 5, compressive strength of mean 50
MPa and shape a = 4 (independent seeds; keyed by the original cell index, so the rock is the same for any
number of MPI ranks; `--weibull-E none --weibull-strength none` makes the rock homogeneous), ν = 0.25
uniform. The top face moves down by Δd = 3.55e-3 mm per step. Cells whose damage reaches D_c are cut by
the element partition method along their Mohr–Coulomb plane (shear) or normal to the most tensile
principal stress (tension), and their faces carry contact (frictionless by default, Coulomb with
`--friction`). The paper shows scattered damage in the weak cells, crack initiation near step 175 (d =
0.621 mm), then a very short, brittle rupture along a shear fault; what our runs show is measured in
docs/case_heterogeneous_cylinder.md.

Choices where the paper is silent (all options):
* platens: frictionless rollers (top and bottom hold u_z only; one base vertex pinned in x and y and a
  second one in y remove the rigid motions), so the homogeneous state is exactly uniaxial and the fault
  comes from the heterogeneity alone; `--platens clamped` holds the ends in x and y too (end cones);
* σ_t = σ_c/10 and φ = 30° (rockfrac_fx.materials.damage defaults), the tensile strength scaled by the
  same Weibull multiplier as σ_c (a weak cell is weak in both); tension onset by stress (the Mohr–Coulomb
  tension cut-off): by strain, the Poisson strain of uniaxial compression would fail every cell in
  tension at σ_t/ν = 20 MPa, before any shear;
* steps: 300 (d = 1.065 mm, mean strain 5.3e-4 = 0.78 σ_c/E): the heterogeneous specimen peaks well
  below σ_c (docs/case_heterogeneous_cylinder.md), so 300 steps pass the peak with a margin;
* a cut cell keeps `--residual-bulk` = 1e-2 of its bulk stiffness: with 1e-6 (the element partition
  default) or 1e-3 the re-solve of the rupture step diverges (DIVERGED_MAX_IT) and the run stops two
  steps past the peak; with 1e-2 it goes on through the rupture (the ruptured specimen carries ~0.3 %
  of the peak). Before the rupture only a few isolated cells are cut, so the choice does not move the
  peak.

    make cylinder
    # = bin/fx mpirun -n 2 python3 cases/heterogeneous_cylinder.py --out results/heterogeneous_cylinder
"""

from __future__ import annotations

import argparse
import math
import sys

from mpi4py import MPI

from meshes.gmsh_shapes import cylinder_mesh
from rockfrac_fx.case import (
    Curve,
    add_contact_arguments,
    add_path_arguments,
    add_platens_argument,
    add_weibull_arguments,
    case_parser,
    contact,
    damage_law,
    end_supports,
    run_case,
)
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed, Point
from rockfrac_fx.materials.damage import TENSION_ONSETS, DamageParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import (
    MODULUS_RANGE,
    MODULUS_WHY,
    STRESS_RANGE,
    STRESS_WHY,
    check_choice,
    check_finite_range,
    check_modulus,
    check_stress,
    interval,
    run_cli,
)

H, R = 2.0, 0.5                    # paper Table 2 [m]
E_MEAN, NU, SIGMA_C_MEAN = 73.5e9, 0.25, 50.0e6
PAPER_MESH_SIZE = 0.0506           # meshes.gmsh_shapes: 57,181 tets (paper 57,153)
PAPER_INCREMENT_MM = 3.55e-3
DEFAULT_STEPS = 300
RESIDUAL_BULK = 1e-2


def add_options(p: argparse.ArgumentParser) -> None:
    checked(p, "--mesh-size", type=float, default=PAPER_MESH_SIZE,
            check=lambda v: check_finite_range("mesh-size", v, low=0.02, high=0.5),
            help="target tetrahedron size [m], in [0.02, 0.5]; the default is the paper's mesh (57k tets), "
                 "0.15 gives 2.5k tets (fast, coarse fault)")
    checked(p, "--increment", type=float, default=PAPER_INCREMENT_MM,
            check=lambda v: check_finite_range("increment", v, low=0.0, high=1.0, low_open=True),
            help="top displacement per step [mm], in (0, 1]; total = steps × increment")
    checked(p, "--E", type=float, default=E_MEAN, check=lambda v: check_modulus("E", v),
            help=f"mean Young's modulus [Pa], in {interval(*MODULUS_RANGE)}: {MODULUS_WHY}")
    checked(p, "--nu", type=float, default=NU,
            check=lambda v: check_finite_range("nu", v, low=0.0, high=0.5, high_open=True),
            help="Poisson's ratio (uniform), in [0, 0.5)")
    checked(p, "--sigma-c", type=float, default=SIGMA_C_MEAN, check=lambda v: check_stress("sigma-c", v),
            help=f"mean uniaxial compressive strength [Pa], in {interval(*STRESS_RANGE)}: {STRESS_WHY}; "
                 "σ_t = σ_c/10 with the same multiplier")
    add_weibull_arguments(p, stiffness=5.0, strength=4.0)
    add_contact_arguments(p, residual_bulk=RESIDUAL_BULK)
    add_path_arguments(p, events=True)
    add_platens_argument(p, rollers="one base vertex pinned in x and y, a second one in y")
    checked(p, "--tension-onset", default="stress",
            check=lambda v: check_choice("tension-onset", v, TENSION_ONSETS),
            help="tensile failure by the principal stress (cut-off) or by the principal strain (paper "
                 "eq. 11; fails every cell in tension at σ_t/ν under uniaxial compression)")


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/heterogeneous_cylinder", steps=DEFAULT_STEPS, rule=None, nodes=None)
    add_options(p)
    return p




def supports(platens: str) -> list[Fixed]:
    """The ends of `--platens`; on rollers the base vertices (0, 0, 0) and (R, 0, 0) are pinned."""
    return end_supports(platens, [Fixed(Point((0.0, 0.0, 0.0)), (0, 1)), Fixed(Point((R, 0.0, 0.0)), (1,))])


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    """The scene of the options: Weibull fields of E and the strengths (σ_t = σ_c/10 with the same
    multiplier), ν uniform; the top pushed down (negative total)."""
    domain = cylinder_mesh(comm, height=H, radius=R, size=args.mesh_size)
    ratio = DamageParameters().sigma_t / DamageParameters().sigma_c
    law = damage_law(domain, args, E=args.E, nu=args.nu, sigma_c=args.sigma_c, sigma_t=args.sigma_c * ratio,
                     tension_onset=args.tension_onset)
    epm = ElementPartition(domain, contact(args), grow=True)
    total = -args.steps * args.increment * 1e-3
    return Scene(domain, law, supports(args.platens), [Displacement(Face("zmax"), 2, total)],
                 solver_options=solver_options(args), epm=epm, name="heterogeneous_cylinder")


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    scene = build(args)

    def peak_stress(marks: dict) -> dict:
        """The peak as a mean axial stress F/(πr²), absolute and over the mean σ_c."""
        if marks.get("peak") is None:
            return {}
        stress = marks["peak"]["force"] / (math.pi * R**2)
        return {"peak_stress_MPa": 1e-6 * stress, "peak_stress_over_sigma_c": stress / args.sigma_c}

    return run_case(scene, args, title="heterogeneous cylinder in compression",
                    curve=Curve(xlabel="top displacement [mm]", ylabel="axial force [MN]",
                                x_scale=-1e3, y_scale=-1e-6),
                    parameters={"height": H, "radius": R, "total_displacement": scene.total_load},
                    extra_summary=peak_stress)


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
