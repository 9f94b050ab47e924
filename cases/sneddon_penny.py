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
from rockfrac_fx.cli import add_common_arguments, checked, solver_options, stepper_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.flaws import disc
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Face, Fixed
from rockfrac_fx.materials.elastic import Elastic
from rockfrac_fx.mesh_check import check_mesh
from rockfrac_fx.run import Run, log0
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


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False,
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_common_arguments(ap, out="results/sneddon_penny", rule=None, steps=1)
    checked(ap, "--cells", type=int, default=12, check=lambda v: check_int_range("cells", v, 2, MAX_CELLS),
            help=f"cells per 4 radii along x and y, in {interval(2, MAX_CELLS)}")
    checked(ap, "--E", type=float, default=30.5e9, check=lambda v: check_modulus("E", v),
            help=f"Young's modulus [Pa], in {interval(*MODULUS_RANGE)}: {MODULUS_WHY}")
    checked(ap, "--nu", type=float, default=0.2,
            check=lambda v: check_finite_range("nu", v, low=0.0, high=0.5, high_open=True),
            help="Poisson's ratio, in [0, 0.5)")
    checked(ap, "--pressure", type=float, default=1.0e6, check=lambda v: check_stress("pressure", v),
            help=f"fluid pressure p [Pa], in {interval(*STRESS_RANGE)}: {STRESS_WHY}")
    checked(ap, "--radius", type=float, default=1.0,
            check=lambda v: check_finite_range("radius", v, *RADIUS_RANGE, hint=f" m: {RADIUS_WHY}"),
            help=f"crack radius a [m], in {interval(*RADIUS_RANGE)}: {RADIUS_WHY} (the block is 4a)")
    args = ap.parse_args(argv)
    law = Elastic(args.E, args.nu)
    a, n = args.radius, args.cells
    L = 4 * a
    # z nodes: 2n + 2, so the plane z = 0 runs through the middle of a cell layer
    domain = box_mesh(MPI.COMM_WORLD, (L, L, 2 * L), (n + 1, n + 1, 2 * n + 2), origin=(0.0, 0.0, -L))
    check_mesh(domain)
    epm = ElementPartition(domain, ContactParameters(),
                           flaws=[disc((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), a, pressurised=True, name="penny")],
                           pressure=args.pressure, grow=False)
    scene = Scene(domain, law,
                  fixed=[Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,)),
                         Fixed(Face("zmin"), (2,)), Fixed(Face("zmax"), (2,))],
                  driven=[], epm=epm, solver_options=solver_options(args), name="sneddon_penny")
    volume_form = epm.opening_volume(scene.u, scene.dx)
    reference = sneddon_volume(args.E, args.nu, args.pressure, a)
    log0(domain.comm, f"sneddon: {domain.topology.index_map(3).size_global} tets, "
                      f"{epm.cells.count()} cut cells (quarter model)")
    run = Run(scene, args.out, stepper_options(args), fields=[scene.u],
              observables={"pressure": lambda: float(epm.pressure.value),
                           "opening_volume": lambda: 4 * compat.assemble_scalar(volume_form, domain.comm)},
              parameters=vars(args) | {"p": args.pressure, "a": a},   # every option: a restart compares them
              load_scale=args.pressure, load_name="pressure",
              checkpoint_every=args.checkpoint_every, restart=args.restart)
    def volumes() -> dict:
        volume = run.column("opening_volume")
        computed = float(volume[-1]) if len(volume) else float("nan")   # nan: no step converged
        return {"opening_volume": computed, "sneddon_volume": reference, "volume_ratio": computed / reference,
                "crack_area": 4 * epm.cells.area(), "disc_area": float(np.pi * a**2)}

    code = run.execute(extra_summary=volumes)
    log0(domain.comm, f"opening volume {run.summary['opening_volume']:.4e} m³, Sneddon {reference:.4e} m³, "
                      f"ratio {run.summary['volume_ratio']:.3f}")
    return code


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
