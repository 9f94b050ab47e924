"""Paper case 1: two sawed horizontal rectangular cracks in a block pulled in tension (VMIB + EPM).

Scene (paper, Figs. 2–3; Table 1 rock: E = 30.5 GPa, ν = 0.2, ε_t = 0.105e-3, c = 0.15, n = 4, contact
K_n = 1 GPa, K_s = 1e-8 GPa, h = 1 mm): a cubic specimen meshed by 12 × 24 × 34 nodes, 5 tets per grid
cell (41,745 tets), pulled along z by displacement control in 120 steps of Δd = 0.025 ε_t L.
The paper's text gives neither the dimensions nor the flaw geometry; ours (its "× 1" in Δd is L = 1 m):
- the cube is 1 m; the cracks are sawed through the whole thickness (x) and are horizontal (normal z),
  0.3 m long in y, centred at (y, z) = (0.4, 0.45) and (0.6, 0.55): their inner tips overlap by 0.1 m, so
  the growing cracks feel each other, deviate toward each other and coalesce;
- the bottom face is held in z, the top face moves up; the nodes nearest to the centres of both faces
  are held in x and y against rigid motion (with even node counts a 2 × 2 patch of nodes, which also
  holds their lateral contraction locally). The scene is then symmetric under the half-turn about the
  x axis through the centre, and so is the mesh when ny + nz is even (the paper's 24 + 34 is).
  `--platens clamped` holds both faces in x and y instead (bonded rigid platens; the same symmetry).
  On rollers the two halves, once the offset cracks have linked, slide against each other along y and
  only the centre patches resist it: at the paper's mesh their cells are cut last, and the run stops
  there without equilibrium (docs/case_two_horizontal_cracks.md); clamped ends cannot slide.
Cracks grow from the four tips (mode I: cut normals along z, the most tensile principal strain of each
fully softened cell); the flaw planes are put half a cell off the grid's node planes.

    make two-horizontal-cracks   # bin/fx mpirun -n 2 python3 cases/two_horizontal_cracks.py
"""

import argparse
import math
import sys

from mpi4py import MPI

from meshes.box import box_mesh, grid_spacing, mid_layer
from rockfrac_fx.case import (
    add_contact_arguments,
    add_path_arguments,
    add_platens_argument,
    add_vmib_arguments,
    case_parser,
    contact,
    end_supports,
    run_case,
    vmib_law,
)
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.epm.flaws import rectangle
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed, Point
from rockfrac_fx.materials.vmib import VMIBParameters
from rockfrac_fx.run import log0
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import ParameterError, check_finite_range, run_cli

L = 1.0


def crack_planes(nodes, length: float, overlap: float, spacing: float) -> list[float]:
    """The crack planes z (mid-layer) of the options, checked against each other and the mesh: the mesh
    resolves a crack (a cell along y no longer than it), the overlap is at most the length (the lower
    crack stays on the −y side, the upper on the +y side), the outer tips stay a cell inside the block,
    the planes lie in different cell layers."""
    _, hy, hz = grid_spacing((L, L, L), nodes)
    if hy > length:
        fewest = math.ceil(1 + L / length)
        raise ParameterError(f"nodes (y) = {nodes[1]}: cells of {hy:.4g} m along y are longer than the "
                             f"cracks (length = {length} m); use at least {fewest} nodes along y or longer "
                             "cracks")
    if overlap > length:
        raise ParameterError(f"overlap = {overlap}, length = {length}: the overlap must be at most the crack "
                             "length (a longer one puts the lower crack on the +y side of the upper one)")
    if length - overlap / 2 > L / 2 - hy:
        raise ParameterError(f"length = {length}, overlap = {overlap}: the outer tips must stay a cell "
                             f"inside the block (length − overlap/2 ≤ {L / 2 - hy:.4g} m with cells of "
                             f"{hy:.4g} m); use shorter cracks, a larger overlap or more nodes along y")
    planes = [mid_layer(L / 2 + sign * spacing / 2, hz) for sign in (-1, 1)]
    if planes[1] - planes[0] < hz:
        raise ParameterError(f"spacing = {spacing}: both cracks fall in one cell layer of height "
                             f"{hz:.4g} m; use spacing ≥ {hz:.4g} m or more nodes along z")
    return planes


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/two_horizontal_cracks", steps=120, nodes=(12, 24, 34))
    checked(p, "--increment", type=float, default=0.025,
            check=lambda v: check_finite_range("increment", v, low=0.0, high=1.0, low_open=True),
            help="top displacement per step in units of ε_t·L, in (0, 1]")
    checked(p, "--length", type=float, default=0.3,
            check=lambda v: check_finite_range("length", v, low=0.0, high=0.45, low_open=True),
            help="crack length along y [m], in (0, 0.45], at least a cell along y, and length − overlap/2 "
                 "at most 0.5 m less a cell (the outer tips a cell inside the block)")
    checked(p, "--overlap", type=float, default=0.1,
            check=lambda v: check_finite_range("overlap", v, low=-0.3, high=0.3),
            help="overlap of the inner tips along y [m] (negative: a gap), in [-0.3, 0.3] and at most "
                 "--length (a longer overlap would put the cracks on each other's side)")
    checked(p, "--spacing", type=float, default=0.1,
            check=lambda v: check_finite_range("spacing", v, low=0.0, high=0.5, low_open=True),
            help="vertical distance between the crack planes [m], in (0, 0.5]")
    add_contact_arguments(p)
    add_platens_argument(p, rollers="the nodes nearest the face centres held in x and y")
    add_vmib_arguments(p, paper_band=L / 33)
    add_path_arguments(p)
    return p


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    params = VMIBParameters()
    planes = crack_planes(args.nodes, args.length, args.overlap, args.spacing)
    half = args.length / 2
    domain = box_mesh(comm, (L, L, L), tuple(args.nodes))
    flaws = [rectangle((L / 2, L / 2 + sign * (half - args.overlap / 2), z), (0, 0, 1), (0, 1, 0), half, L,
                       name=name) for sign, z, name in zip((-1, 1), planes, ("lower", "upper"), strict=True)]
    epm = ElementPartition(domain, contact(args), flaws=flaws, grow=True)
    fixed, driven = supports(args, params)
    return Scene(domain, vmib_law(args, params), fixed=fixed, driven=driven,
                 solver_options=solver_options(args), epm=epm, name="two_horizontal_cracks")


def supports(args: argparse.Namespace, params: VMIBParameters) -> tuple[list[Fixed], list[Displacement]]:
    """The ends of `--platens` (on rollers the nodes nearest the centres of the bottom and top faces
    are held in x and y), the top pulled along z to the total displacement of the run (steps ×
    increment × ε_t L)."""
    centre = (L / 2, L / 2)
    pins = [Fixed(Point((*centre, 0.0)), (0, 1)), Fixed(Point((*centre, L)), (0, 1))]
    fixed = end_supports(args.platens, pins)
    return fixed, [Displacement(Face("zmax"), 2, args.steps * args.increment * params.eps_t * L)]


def main(argv: list[str]) -> int:
    """Run the scene; summary.json's parameters hold the crack planes it used (`crack_planes_z`): the
    mid-layers nearest to the requested ones, so the cracks' distance is `--spacing` only to within a
    cell (e.g. 0.154 m for 0.1 on 14 nodes along z), and a mesh study keeps its geometry only on meshes
    whose mid-layers hold the planes."""
    args = parser().parse_args(argv)
    scene = build(args)
    planes = [float(flaw.center[2]) for flaw in scene.epm.flaws]
    log0(scene.domain.comm, f"crack planes at z = {planes[0]:.4g}, {planes[1]:.4g} m: "
                            f"{planes[1] - planes[0]:.4g} m apart (--spacing {args.spacing:g}, on the "
                            "nearest mid-layers)")
    return run_case(scene, args, title="two horizontal cracks in tension",
                    parameters={"crack_planes_z": planes})


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
