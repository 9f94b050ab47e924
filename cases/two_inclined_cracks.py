"""Paper example 2: two sawed inclined cracks in a VMIB cube under uniaxial compression (wing cracks).

Scene: a cube of side L = 1 m of the paper's rock (Table 1: E = 30.5 GPa, ν = 0.2, ε_t = 0.105e-3,
c = 0.15, n = 4; ε_c = 10 ε_t, our choice) meshed with 26³ nodes (78,125 tets, 5 per grid cube). Two
parallel rectangular flaws, sawed through the whole thickness (y), dip 45° towards −x (they rise to
the right, "/", in the x–z view) — the stepped geometry of Bobet & Einstein (1998): the lower flaw
sits left of the upper one, and the "bridge" joins the lower flaw's upper (inner) tip to the upper
flaw's lower (inner) tip; by default the inner tips lie one above the other, 2a apart (`--bridge`).
Flaw length 2a = 0.2 L (Bobet & Einstein: 12.7 mm flaws in a 76 mm wide specimen, 0.17; the paper's
text gives no dimensions). The pair is point-symmetric about the cube centre; the planes are moved off
the mesh nodes and the length adjusted, each by less than half a cell, to keep it so. The flaw faces
close under the load and press on each other through the contact of the element partition method (Table 1:
K_n = 1 GPa, K_s = 1e-8 GPa, h = 1 mm: frictionless sliding, as in the paper; `--friction μ` adds a
Coulomb cap μ·t_n instead).

Loading (the paper's Fig. 4 is not in its text; our choice): the bottom face on rollers (u_z = 0),
the top face pushed down (u_z = −d) by displacement control, sides free. Rigid motion is pinned by
the nodes nearest to the centres of both loaded faces (held in x and y: the platens keep the specimen
centred) and by the nodes nearest to (L, L/2, 0) and (0, L/2, L) (held in y: no spin about z); with
even node counts "nearest" is a tied patch of nodes, which also holds their Poisson expansion locally. The
whole scene — mesh, flaws, supports — is invariant under the 180° rotation about the y axis through
the cube centre, so the crack pattern is too.

Increment: the paper gives Δd = 0.002·ε_t·1 per step but writes it as 0.0209e-3 mm, ten times less
than its own formula (0.21e-3 mm), and neither reaches growth: VMIB breaks bonds only in lateral
tension, and the first growth measured on a 11³-node mesh is near a mean axial strain of 1.5 ε_t
(docs/case_two_inclined_cracks.md), while 120 steps of the formula's 0.002 ε_t·L end at 0.24 ε_t, in
the elastic range. We keep the paper's 120 steps and take ten times its formula, 0.02 ε_t·L per step
(`--increment`, in units of ε_t·L): 2.4 ε_t in all, past the onset.

Expected (paper Fig. 5): wing cracks from the flaw tips, first normal to the flaw, then turning along
the load; the wings from the inner tips join across the bridge.

    make two-inclined-cracks
    # = bin/fx mpirun -n 2 python3 cases/two_inclined_cracks.py --out results/two_inclined_cracks
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
from mpi4py import MPI

from cases.cube_compression import (
    COMPRESSION,
    L,
    built_half_lengths,
    check_resolves,
    clear_of_sections,
    compression_scene,
    off_node_shift,
)
from rockfrac_fx.case import (
    add_contact_arguments,
    add_path_arguments,
    add_vmib_arguments,
    case_parser,
    run_case,
)
from rockfrac_fx.cli import checked
from rockfrac_fx.epm.flaws import Flaw, dip_vector, inclined_normal, rectangle
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import ParameterError, check_finite_range, run_cli

MAX_FLAW_LENGTH = 0.8 * L
MAX_BRIDGE = 0.8 * L


def inclined_flaws(nodes, length: float, angle: float, bridge: tuple[float, float]) -> list[Flaw]:
    """The two parallel through-thickness flaws, point-symmetric about the cube centre; `bridge` is
    (Δx, Δz) from the lower flaw's inner (upper) tip to the upper flaw's inner (lower) tip. The planes
    are moved off the mesh nodes (less than half a cell) and the length adjusted (less than half a
    cell) so no section centroid lies on a flaw tip. Refused: a mesh that does not resolve the flaws,
    an upper flaw whose centre is not above the lower one's, a flaw within half a cell of the cube's
    faces, flaws that overlap along the dip with their planes under a cell apart (they would cut the
    same cells: interpenetrating)."""
    a = length / 2
    h = check_resolves(nodes, length, f"flaw-length = {length}")
    normal = inclined_normal(angle, 180.0)        # dips towards −x: rises towards +x
    up = -dip_vector(angle, 180.0)                # up-dip unit vector (cos, 0, sin)
    geometry = f"bridge = ({bridge[0]:g}, {bridge[1]:g}), flaw-length = {length}"
    rise = bridge[1] + length * up[2]             # the upper flaw's centre above the lower one's
    if rise <= 0:
        raise ParameterError(f"{geometry}: the upper flaw's centre lies {-rise:.4g} m below the lower one's "
                             "(DZ + flaw-length·sin(angle) must be > 0: the upper flaw above the lower one)")
    half = np.array([bridge[0], 0.0, bridge[1]]) / 2
    middle = np.full(3, L / 2)
    upper = middle + half + a * up                # the inner tips at middle ∓ half
    upper = upper + off_node_shift(upper, normal, nodes, h) * normal
    lower = 2 * middle - upper                    # the 180° rotation about the y axis through the middle
    for name, c in (("lower", lower), ("upper", upper)):
        if np.any(c - a * np.abs(up) < 0.5 * h) or np.any(c + a * np.abs(up) > L - 0.5 * h):
            tips = [np.round(c - a * up, 4).tolist(), np.round(c + a * up, 4).tolist()]
            raise ParameterError(f"bridge/flaw-length: the {name} flaw reaches within half a cell "
                                 f"({0.5 * h:.4g} m) of the cube's faces (tips at {tips[0]}, {tips[1]}); use "
                                 "a shorter flaw, another bridge or more nodes")
    offset = upper - lower
    apart, along = abs(float(offset @ normal)), float(offset @ up)
    if abs(along) < length and apart < h:
        raise ParameterError(f"{geometry}: the flaws overlap along the dip ({length - abs(along):.4g} m) "
                             f"with their planes {apart:.4g} m apart, under a cell ({h:.4g} m): they would "
                             "cut the same cells")
    # half width 0.6 L > L/2: sawed through the whole thickness y
    upper_flaw = clear_of_sections(lambda s: rectangle(upper, normal, up, s * a, 0.6 * L, name="upper"),
                                   nodes, h)
    a = upper_flaw.half_lengths[0]
    return [rectangle(lower, normal, up, a, 0.6 * L, name="lower"), upper_flaw]


def check_bridge(values: list[float]) -> list[float]:
    for name, value in zip(("bridge DX", "bridge DZ"), values, strict=True):
        check_finite_range(name, value, low=-MAX_BRIDGE, high=MAX_BRIDGE)
    return values


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/two_inclined_cracks", steps=120, nodes=(26, 26, 26))
    checked(p, "--increment", type=float, default=0.02,
            check=lambda v: check_finite_range("increment", v, low=0.0, high=1.0, low_open=True),
            help="shortening per step in units of ε_t·L (the paper's formula: 0.002, elastic "
                 "throughout; see the module docstring); the total is steps × increment, in (0, 1]")
    checked(p, "--flaw-length", type=float, default=0.2,
            check=lambda v: check_finite_range("flaw-length", v, low=0.0, high=MAX_FLAW_LENGTH,
                                               low_open=True),
            help=f"flaw length 2a along its dip [m], L = 1 m, in (0, {MAX_FLAW_LENGTH:g}] and at least a "
                 "cell; built adjusted by less than half a cell (summary.json: built_half_lengths)")
    checked(p, "--angle", type=float, default=45.0,
            check=lambda v: check_finite_range("angle", v, low=10.0, high=80.0),
            help="flaw inclination from horizontal [deg], in [10, 80]")
    checked(p, "--bridge", type=float, nargs=2, default=[0.0, 0.2], metavar=("DX", "DZ"), check=check_bridge,
            help=f"from the lower flaw's inner tip to the upper flaw's inner tip [m], each in "
                 f"[{-MAX_BRIDGE:g}, {MAX_BRIDGE:g}]; the upper flaw's centre above the lower one's "
                 "(DZ + flaw-length·sin(angle) > 0), both half a cell inside the cube, and flaws that "
                 "overlap along the dip at least a cell apart")
    add_contact_arguments(p)
    add_vmib_arguments(p, paper_band=L / 25)
    add_path_arguments(p)
    return p


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    """The scene of the options (as `parser()` checks them)."""
    flaws = inclined_flaws(args.nodes, args.flaw_length, args.angle, tuple(args.bridge))
    return compression_scene(args, flaws, "two_inclined_cracks", comm)


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    scene = build(args)
    built = built_half_lengths(scene.epm.flaws)
    return run_case(scene, args, title="two inclined cracks, uniaxial compression",
                    curve=COMPRESSION, parameters={"built_half_lengths": built,
                                                   "built_flaw_length": 2 * built["upper"][0]})


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
