"""Paper example 3: an embedded inclined elliptical crack in a VMIB cube under compression (3D wings).

Scene: a cube of side L = 1 m of the paper's rock (Table 1: E = 30.5 GPa, ν = 0.2, ε_t = 0.105e-3,
c = 0.15, n = 4; ε_c = 10 ε_t, our choice) meshed with 32³ nodes (148,955 tets, 5 per grid cube). An
elliptical flaw at the centre, dipping 45° towards +x (the inclination of largest shear under axial
load; `--angle`), semi-axis a = 0.2 m along the dip (its "upper" and "lower" tips) and b = 0.15 m along
the strike y (its "side" tips) — the paper's text gives no dimensions (its Fig. 7): our choice. The
crack plane is moved along its normal by less than half a cell so that it passes no mesh node, and its
semi-axes are scaled by less than h/(4a) so that no section centroid lies on its edge. Under
compression its faces close and slide on each other: the contact of the element partition method
(Table 1: K_n = 1 GPa, K_s = 1e-8 GPa, h = 1 mm — frictionless sliding, as in the paper; `--friction μ`
adds a Coulomb cap μ·t_n instead, which lowers the driving shear σ sinβ(cosβ − μ sinβ)).

Loading (our choice, as in cases/two_inclined_cracks.py): the bottom face on rollers (u_z = 0), the top
face pushed down (u_z = −d), sides free; rigid motion pinned by the nodes nearest to the centres of
both loaded faces (x, y) and by those nearest to (L, L/2, 0) and (0, L/2, L) (y). (Unlike the two-flaw
scene it is not point-symmetric: the shift off the nodes moves the crack off the centre.)

Increment: the paper gives Δd = 0.005·ε_t·1 per step, written as 0.0524e-3 mm — ten times less than
its own formula (0.525e-3 mm). 210 steps of the formula shorten the cube by 1.05 ε_t·L, but VMIB
breaks bonds only in lateral tension and the first cut cells appeared at 1.3 ε_t (16³ nodes,
docs/case_elliptical_crack.md): the paper's run would stay elastic. We keep its 210 steps and take twice
its formula, 0.01 ε_t·L per step (`--increment`, in units of ε_t·L): 2.1 ε_t in all, past the onset.

Expected (paper Fig. 8): wings from the upper and lower tips (mode II), parallel to the load; slower
growth at the side tips, rotating towards the lateral faces (mode III).

    make elliptical-crack
    # = bin/fx mpirun -n 2 python3 cases/elliptical_crack.py --out results/elliptical_crack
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
from rockfrac_fx.epm.flaws import Flaw, dip_vector, ellipse, inclined_normal
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import ParameterError, check_finite_range, run_cli

MAX_SEMI_AXIS = 0.45 * L


def inclined_ellipse(nodes, a: float, b: float, angle: float) -> Flaw:
    """The elliptical flaw at the cube centre, semi-axis a down the dip (towards +x), b along y."""
    h = check_resolves(nodes, 2 * min(a, b), f"a = {a}, b = {b}")
    normal, down = inclined_normal(angle, 0.0), dip_vector(angle, 0.0)
    middle = np.full(3, L / 2)
    center = middle + off_node_shift(middle, normal, nodes, h) * normal
    reach = np.array([a * abs(down[0]), b, a * abs(down[2])])
    if np.any(center - reach < 0.5 * h) or np.any(center + reach > L - 0.5 * h):
        raise ParameterError(f"semi-axes a = {a}, b = {b}: the ellipse reaches within half a cell "
                             f"({0.5 * h:.4g} m) of the cube's faces; use smaller semi-axes or more nodes")
    return clear_of_sections(lambda s: ellipse(center, normal, down, s * a, s * b, name="ellipse"), nodes, h)


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/elliptical_crack", steps=210, nodes=(32, 32, 32))
    checked(p, "--increment", type=float, default=0.01,
            check=lambda v: check_finite_range("increment", v, low=0.0, high=1.0, low_open=True),
            help="shortening per step in units of ε_t·L (the paper's formula: 0.005, elastic "
                 "throughout; see the module docstring); the total is steps × increment, in (0, 1]")
    for option, default, what in (("a", 0.2, "along the dip (upper/lower tips)"),
                                  ("b", 0.15, "along the strike y (side tips)")):
        checked(p, f"--{option}", type=float, default=default,
                check=lambda v, o=option: check_finite_range(o, v, low=0.0, high=MAX_SEMI_AXIS,
                                                             low_open=True),
                help=f"semi-axis {what} [m], L = 1 m, in (0, {MAX_SEMI_AXIS:g}], 2·min(a, b) at least a cell "
                     "and the ellipse half a cell inside the cube; built scaled by less than h/(4a) "
                     "(summary.json: built_half_lengths)")
    checked(p, "--angle", type=float, default=45.0,
            check=lambda v: check_finite_range("angle", v, low=10.0, high=80.0),
            help="inclination from horizontal [deg], in [10, 80]")
    add_contact_arguments(p)
    add_vmib_arguments(p, paper_band=L / 31)
    add_path_arguments(p)
    return p


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    """The scene of the options (as `parser()` checks them)."""
    flaw = inclined_ellipse(args.nodes, args.a, args.b, args.angle)
    return compression_scene(args, [flaw], "elliptical_crack", comm)


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    scene = build(args)
    return run_case(scene, args, title="inclined elliptical crack, uniaxial compression", curve=COMPRESSION,
                    parameters={"built_half_lengths": built_half_lengths(scene.epm.flaws)})


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
