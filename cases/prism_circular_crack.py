"""An embedded 45° circular crack in a rock prism under uniaxial compression: damage + element partition.

Scene (paper Table 3, Figs. 18–19): a prism 0.1 × 0.1 × 0.3 m (z the long axis) holding at its centre a
disc flaw of radius 0.02 m inclined 45° to the load axis (its normal (−1, 0, 1)/√2 lies in the x–z
plane); the default mesh is the paper's (143,178 tets refined around the disc; the paper has 142,480).
The top face moves down by Δd per step. The disc cuts its cells before the first step; their faces
carry contact (frictionless by default: the paper's K_s = 1e-8 GPa; Coulomb with `--friction`), so the
closed flaw slides and loads its rim in mixed mode II/III. Rock: isotropic scalar damage (docs/design.md §5)
with Table 3's E = 73.5 GPa, ν = 0.25 and critical stress σ_c = 50 MPa — exactly the
DamageParameters defaults; Table 3 gives no σ_t, φ, λ, D_c nor heterogeneity, so these keep the
defaults (σ_t = 5 MPa, φ = 30°, λ = 0.1, D_c = 0.95) and the rock is homogeneous unless
`--weibull-E/--weibull-strength` are given. Tension onset by strain (the paper's eq. 11, ε_3 = σ_t/E).
Cells reaching D_c are cut normal to the most tensile principal stress (tension) or along the
Mohr–Coulomb plane (shear). Expected: wing cracks from the upper and lower rim growing parallel to the
load, and lateral (mode III) growth from the sides of the rim towards the free surfaces y = 0, 0.1.

Outputs beyond the standard ones (rockfrac_fx.case): section_y.png, the x–z section at y = 0.05 m (the
paper's Fig. 18): damage of the cells the plane cuts, the crack polygons' traces (red) and the initial
flaw (dashed); cut cells grey.

Does the paper's load reach growth? 800 × 3.55e-5 mm = 0.0284 mm is a mean strain of 9.5e-5 (7 MPa
if elastic), far below σ_c, but the rim concentrates the tensile strain: one linear (contact) solve
at the full load puts the first tensile onset at step 287 on the paper's mesh (0.0102 mm, mean stress
2.5 MPa), 453 on a 18k-tet mesh and 610 on the 3k-tet one (docs/case_prism_circular_crack.md): it
does, so the defaults keep the paper's Δd and 800 steps (the onset moves with the mesh: the rim's
concentration is resolved by the cells that touch it).

Numerical choice: a cut cell keeps `--residual-bulk` = 1e-3 of its bulk stiffness (the element
partition default 1e-6 makes the re-solves diverge, DIVERGED_MAX_IT, as soon as new cut cells cluster
at the rim). The residual stiffens the flaw's slip by about residual·a/h ≤ 1 % (a = 20 mm, h = 2 mm).

    make prism-crack
    # = bin/fx mpirun -n 2 python3 cases/prism_circular_crack.py --out results/prism_circular_crack
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

from meshes.gmsh_shapes import prism_mesh
from rockfrac_fx import compat
from rockfrac_fx.case import (
    Curve,
    add_contact_arguments,
    add_path_arguments,
    add_weibull_arguments,
    case_parser,
    contact,
    damage_law,
    run_case,
)
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.epm.flaws import Flaw, disc, inclined_normal
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.epm.partition import cut_tetrahedra
from rockfrac_fx.loading import Displacement, Face, Fixed, Point
from rockfrac_fx.materials.damage import TENSION_ONSETS
from rockfrac_fx.output import gather_cells
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import check_choice, check_finite_range, run_cli

LX, LY, LZ = 0.1, 0.1, 0.3          # paper Table 3 [m]
PAPER_RADIUS, PAPER_DIP = 0.02, 45.0
PAPER_INCREMENT_MM = 3.55e-5
DEFAULT_STEPS = 800
SECTION_Y = 0.05
RESIDUAL_BULK = 1e-3


def add_options(p: argparse.ArgumentParser) -> None:
    checked(p, "--mesh-size", type=float, default=0.0049,
            check=lambda v: check_finite_range("mesh-size", v, low=0.002, high=0.05),
            help="tetrahedron size away from the flaw [m], in [0.002, 0.05]; default: the paper's mesh")
    checked(p, "--refine-size", type=float, default=0.002,
            check=lambda v: check_finite_range("refine-size", v, low=0.0005, high=0.05),
            help="tetrahedron size within 4 mm of the flaw [m], in [0.0005, 0.05]; default: the paper's "
                 "mesh (--mesh-size 0.02 --refine-size 0.006: 3k tets, fast and coarse)")
    checked(p, "--increment", type=float, default=PAPER_INCREMENT_MM,
            check=lambda v: check_finite_range("increment", v, low=0.0, high=0.1, low_open=True),
            help="top displacement per step [mm], in (0, 0.1]; the default is the paper's (total = steps × "
                 "increment; onset near step 290 on the paper's mesh)")
    checked(p, "--radius", type=float, default=PAPER_RADIUS,
            check=lambda v: check_finite_range("radius", v, low=0.0, high=0.045, low_open=True),
            help="radius of the disc flaw [m], in (0, 0.045] (it must stay inside the prism)")
    checked(p, "--dip", type=float, default=PAPER_DIP,
            check=lambda v: check_finite_range("dip", v, low=0.0, high=90.0),
            help="inclination of the flaw from the horizontal plane [degrees], in [0, 90]; its normal stays "
                 "in the x–z plane")
    add_contact_arguments(p, residual_bulk=RESIDUAL_BULK)
    checked(p, "--tension-onset", default="strain",
            check=lambda v: check_choice("tension-onset", v, TENSION_ONSETS),
            help="tensile failure by the principal strain (paper eq. 11) or by the principal stress")
    add_weibull_arguments(p, stiffness=None, strength=None)
    add_path_arguments(p, events=True)


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/prism_circular_crack", steps=DEFAULT_STEPS, rule=None, nodes=None)
    add_options(p)
    return p


def flaw(args: argparse.Namespace) -> Flaw:
    """The disc at the prism's centre, dipping `dip` towards −x (normal (−sin δ, 0, cos δ))."""
    return disc((LX / 2, LY / 2, LZ / 2), inclined_normal(args.dip, 180.0), args.radius,
                axis=(0.0, 1.0, 0.0), name="circular crack")


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    """The scene of the options: Table 3 damage rock (the defaults), optional Weibull fields (σ_t
    scaled by the same multiplier as σ_c), the disc flaw, the top pushed down (negative total)."""
    crack = flaw(args)
    domain = prism_mesh(comm, LX, LY, LZ, size=args.mesh_size, refine_radius=args.radius,
                        refine_normal=tuple(crack.normal), refine_size=args.refine_size)
    law = damage_law(domain, args, tension_onset=args.tension_onset)
    epm = ElementPartition(domain, contact(args), flaws=[crack], grow=True)
    total = -args.steps * args.increment * 1e-3
    # rollers on both ends; one base corner pinned in x, y and a second in y: no rigid motion
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Point((0.0, 0.0, 0.0)), (0, 1)),
             Fixed(Point((LX, 0.0, 0.0)), (1,))]
    return Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, total)],
                 solver_options=solver_options(args), epm=epm, name="prism_circular_crack")


def plane_traces(polygons: np.ndarray, y0: float) -> np.ndarray:
    """(k, 2, 2) x–z segments where the plane y = y0 cuts the (k, 4, 3) polygons (NaN 4th row: triangle)."""
    segments = []
    for poly in polygons:
        p = poly[~np.isnan(poly[:, 0])]
        s = p[:, 1] - y0
        points = []
        for i in range(len(p)):
            a, b = p[i], p[(i + 1) % len(p)]
            sa, sb = s[i], s[(i + 1) % len(p)]
            if (sa < 0) != (sb < 0):
                t = sa / (sa - sb)
                points.append((a + t * (b - a))[[0, 2]])
        if len(points) == 2:
            segments.append(points)
    return np.array(segments).reshape(-1, 2, 2)


def section_figure(scene: Scene, path: Path, radius: float, dip: float, title: str) -> None:
    """section_y.png: the cells the plane y = 0.05 m cuts, coloured by damage (cut cells grey), with the
    traces of the crack polygons (collective; rank 0 draws)."""
    domain, epm = scene.domain, scene.epm
    vertices = compat.cell_vertex_coordinates(domain)
    y = vertices[:, :, 1]
    crossing = (y.min(axis=1) < SECTION_Y) & (y.max(axis=1) > SECTION_Y)
    D = np.where(epm.cells.mask, np.nan, scene.material.damage())   # cut cells: the crack, drawn grey
    cells = gather_cells(domain, crossing, D)
    n = compat.owned_cells(domain)
    parts = domain.comm.gather(epm.cells.partition.polygon[epm.cells.partition.cells < n], root=0)
    if domain.comm.rank != 0:
        return
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection

    coords, values = cells
    section = cut_tetrahedra(coords, np.array([0.0, SECTION_Y, 0.0]), np.array([0.0, 1.0, 0.0]))
    polys = [poly[~np.isnan(poly[:, 0])][:, [0, 2]] for poly in section.polygon]
    cmap = plt.get_cmap("inferno_r").copy()
    cmap.set_bad("lightgrey")
    traces = plane_traces(np.concatenate(parts), SECTION_Y)
    d = np.radians(dip)
    flaw_x = LX / 2 + radius * np.cos(d) * np.array([-1, 1])
    flaw_z = LZ / 2 + radius * np.sin(d) * np.array([-1, 1])
    fig, axes = plt.subplots(1, 2, figsize=(10.0, 7.0), width_ratios=[1.0, 2.2])
    # left: the whole section; right: the central 0.1 × 0.1 m around the flaw
    for ax, zlim in zip(axes, [(0.0, LZ), (LZ / 2 - LX / 2, LZ / 2 + LX / 2)], strict=True):
        pc = PolyCollection(polys, array=np.ma.masked_invalid(values[section.cells]), cmap=cmap,
                            edgecolors="none")
        pc.set_clim(0.0, 1.0)
        ax.add_collection(pc)
        ax.add_collection(LineCollection(traces, colors="red", linewidths=1.2, label="crack polygons"))
        ax.plot(flaw_x, flaw_z, "--", color="tab:blue", lw=1, label="initial flaw")
        ax.set(xlim=(0, LX), ylim=zlim, aspect="equal", xlabel="x [m]", ylabel="z [m]")
    axes[1].legend(loc="lower right", fontsize=8)
    fig.colorbar(pc, ax=axes[1], label="damage D (cut cells grey)", shrink=0.8)
    fig.suptitle(f"{title}: section y = {SECTION_Y} m")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    scene = build(args)
    initial_cut = scene.epm.cells.count()
    title = f"{args.dip:g}° circular crack in a prism"
    code = run_case(scene, args, title=title,
                    curve=Curve(xlabel="top displacement [mm]", ylabel="axial force [kN]",
                                x_scale=-1e3, y_scale=-1e-3),
                    parameters={"lengths": [LX, LY, LZ], "total_displacement": scene.total_load},
                    extra_summary=lambda marks: {"initial_cut_cells": initial_cut,
                                                 "disc_area": math.pi * args.radius**2,
                                                 "section_figure": "section_y.png"})
    section_figure(scene, Path(args.out) / "section_y.png", args.radius, args.dip, title)
    return code


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
