"""Verification: a pressurised penny crack (Sneddon) in a large block, by the element partition method.

Scene: a quarter model — the block [0, L] × [0, L] × [−L, L] with L = 4a, rollers on the symmetry
planes x = 0 and y = 0, top and bottom held in z — holding a disc flaw of radius a at z = 0 centred on
the z axis, its faces under fluid pressure p. Elastic rock (E = 30.5 GPa, ν = 0.2). The flaw cuts the
cells its plane crosses whose section centroid lies inside the disc; their bulk stiffness drops to a
residual and the pressure acts on their partition faces.

Output: summary.json with E, ν, p, a, the computed opening volume of the whole crack (4 × the quarter),
Sneddon's V = 16(1 − ν²) p a³ / (3E) and their ratio; the crack surface; the displacement field.
The volume error is the staircase of the disc's edge on the mesh, and falls as the mesh is refined
(docs/sneddon.md).
"""

import argparse
import sys

import numpy as np
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.case import Curve, case_parser, run_case
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.flaws import disc
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Face, Fixed
from rockfrac_fx.materials.elastic import Elastic
from rockfrac_fx.mesh_check import check_mesh
from rockfrac_fx.run import log0
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import (
    MODULUS_RANGE,
    MODULUS_WHY,
    STRESS_RANGE,
    STRESS_WHY,
    check_finite_range,
    check_int_range,
    check_modulus,
    check_stress,
    interval,
    run_cli,
)

MAX_CELLS = 400
# a scale-free problem; beyond these the mesh coordinates and the opening volume (∝ a³) leave the
# range where the solver's tolerances mean anything
RADIUS_RANGE = (1e-3, 1e3)
RADIUS_WHY = "a millimetre flaw to a kilometre fracture"


def sneddon_volume(E: float, nu: float, p: float, a: float) -> float:
    """Opening volume of a penny crack under internal pressure in an infinite solid."""
    return 16 * (1 - nu**2) * p * a**3 / (3 * E)


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/sneddon_penny", steps=1, rule=None)
    checked(p, "--cells", type=int, default=12, check=lambda v: check_int_range("cells", v, 2, MAX_CELLS),
            help=f"cells per 4 radii along x and y, in {interval(2, MAX_CELLS)}")
    checked(p, "--E", type=float, default=30.5e9, check=lambda v: check_modulus("E", v),
            help=f"Young's modulus [Pa], in {interval(*MODULUS_RANGE)}: {MODULUS_WHY}")
    checked(p, "--nu", type=float, default=0.2,
            check=lambda v: check_finite_range("nu", v, low=0.0, high=0.5, high_open=True),
            help="Poisson's ratio, in [0, 0.5)")
    checked(p, "--pressure", type=float, default=1.0e6, check=lambda v: check_stress("pressure", v),
            help=f"fluid pressure p [Pa], in {interval(*STRESS_RANGE)}: {STRESS_WHY}")
    checked(p, "--radius", type=float, default=1.0,
            check=lambda v: check_finite_range("radius", v, *RADIUS_RANGE, hint=f" m: {RADIUS_WHY}"),
            help=f"crack radius a [m], in {interval(*RADIUS_RANGE)}: {RADIUS_WHY} (the block is 4a)")
    return p


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    a, n = args.radius, args.cells
    L = 4 * a
    # z nodes: 2n + 2, so the plane z = 0 runs through the middle of a cell layer
    domain = box_mesh(comm, (L, L, 2 * L), (n + 1, n + 1, 2 * n + 2), origin=(0.0, 0.0, -L))
    check_mesh(domain)
    epm = ElementPartition(domain, ContactParameters(),
                           flaws=[disc((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), a, pressurised=True, name="penny")],
                           pressure=args.pressure, grow=False)
    return Scene(domain, Elastic(args.E, args.nu),
                 fixed=[Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,)),
                        Fixed(Face("zmin"), (2,)), Fixed(Face("zmax"), (2,))],
                 driven=[], epm=epm, solver_options=solver_options(args), name="sneddon_penny")


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    scene = build(args)
    domain, epm = scene.domain, scene.epm
    volume_form = epm.opening_volume(scene.u, scene.dx)

    def volume() -> float:
        """The whole crack's opening volume: 4 × the quarter model's."""
        return 4 * compat.assemble_scalar(volume_form, domain.comm)

    reference = sneddon_volume(args.E, args.nu, args.pressure, args.radius)

    def volumes(marks: dict) -> dict:
        computed = volume()
        return {"opening_volume": computed, "sneddon_volume": reference, "volume_ratio": computed / reference,
                "crack_area": 4 * epm.cells.area(), "disc_area": float(np.pi * args.radius**2)}

    code = run_case(scene, args, title="pressurised penny crack (Sneddon)", load_name="pressure",
                    curve=Curve(x="pressure", y="opening_volume", xlabel="fluid pressure [MPa]",
                                ylabel="opening volume [cm³]", x_scale=1e-6, y_scale=1e6),
                    observables={"opening_volume": volume}, parameters={"p": args.pressure, "a": args.radius},
                    extra_summary=volumes)
    ratio = volume() / reference
    log0(domain.comm, f"opening volume {volume():.4e} m³, Sneddon {reference:.4e} m³, ratio {ratio:.3f}")
    return code


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
