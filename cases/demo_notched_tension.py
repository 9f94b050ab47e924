"""Demo: a VMIB block with a sawn edge notch pulled in tension until a crack crosses it.

Scene: a 0.1 × 0.1 × 0.2 m block of the paper's rock (Table 1: E = 30.5 GPa, ν = 0.2, ε_t = 0.105e-3,
c = 0.15, n = 4), bottom on rollers, top pulled along z. A notch 0.03 m deep is sawn from the x = 0
face at mid-height: an element-partition flaw that cuts its cells before the first step. After every
step the cells whose worst bond is fully softened are cut too (normal along the most tensile principal
strain), so the crack grows from the notch tip across the block. Past the peak the response snaps
back: under dissipation control (the default) each step dissipates a prescribed energy and the top
displacement is an unknown, so the run follows the falling branch to separation; under
`--control displacement` the stepper can only break cells explicitly or jump, flagged unstable.

    make demo      # bin/fx mpirun -n 2 python3 cases/demo_notched_tension.py --out results/demo
"""

import argparse
import sys

from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx.case import add_path_arguments, add_vmib_arguments, case_parser, run_case, vmib_law
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.flaws import rectangle
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.vmib import VMIBParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import check_finite_range, run_cli

LX, LY, LZ = 0.1, 0.1, 0.2
MAX_NOTCH = 0.9 * LX
MAX_STRAIN = 50.0


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/demo", steps=40, nodes=(7, 7, 13))
    checked(p, "--notch-depth", type=float, default=0.03,
            check=lambda v: check_finite_range("notch-depth", v, low=0.0, high=MAX_NOTCH, low_open=True),
            help=f"notch depth from the x = 0 face [m], in (0, {MAX_NOTCH:g}] (the block is {LX:g} m deep)")
    checked(p, "--max-strain", type=float, default=3.0,
            check=lambda v: check_finite_range("max-strain", v, low=0.0, high=MAX_STRAIN, low_open=True),
            help=f"final mean strain in units of ε_t, in (0, {MAX_STRAIN:g}]")
    add_vmib_arguments(p, paper_band=LZ / 12)
    add_path_arguments(p)
    return p


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    params = VMIBParameters()
    hz = LZ / (args.nodes[2] - 1)
    domain = box_mesh(comm, (LX, LY, LZ), tuple(args.nodes))
    # the notch plane runs through the middle of a cell layer, across the whole width
    depth = args.notch_depth
    notch = rectangle((depth / 2, LY / 2, LZ / 2 + 0.5 * hz * (args.nodes[2] % 2)), (0, 0, 1), (1, 0, 0),
                      depth / 2, 0.6 * LY, name="notch")
    epm = ElementPartition(domain, ContactParameters(), flaws=[notch], grow=True)
    total = args.max_strain * params.eps_t * LZ
    return Scene(domain, vmib_law(args, params),
                 fixed=[Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))],
                 driven=[Displacement(Face("zmax"), 2, total)],
                 solver_options=solver_options(args), epm=epm, name="demo_notched_tension")


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    return run_case(build(args), args, title="VMIB notched block in tension")


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
