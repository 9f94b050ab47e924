"""Demo: a VMIB block with a sawn edge notch pulled in tension until a crack crosses it.

Scene: a 0.1 × 0.1 × 0.2 m block of the paper's rock (Table 1: E = 30.5 GPa, ν = 0.2, ε_t = 0.105e-3,
c = 0.15, n = 4), bottom on rollers, top pulled along z. A notch 0.03 m deep is sawn from the x = 0
face at mid-height: an element-partition flaw that cuts its cells before the first step. After every
step the cells whose worst bond is fully softened are cut too (normal along the most tensile principal
stress), so the crack grows from the notch tip across the block; past the peak the response can snap
back, which the run reports as unstable steps.

    make demo      # bin/fx mpirun -n 2 python3 cases/demo_notched_tension.py --out results/demo
"""

import argparse
import sys

import numpy as np
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx.cli import add_common_arguments, solver_options, stepper_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.flaws import rectangle
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.vmib import VMIB, VMIBParameters
from rockfrac_fx.output import gather_cells, plot_curve, render_cells, render_cracks
from rockfrac_fx.run import Run, log0
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.validate import check_finite_range, check_int_range, run_cli

LX, LY, LZ = 0.1, 0.1, 0.2


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    add_common_arguments(p, out="results/demo", rule="bazant-oh-21", steps=40)
    p.add_argument("--nodes", type=int, nargs=3, default=[7, 7, 13], help="grid nodes nx ny nz")
    p.add_argument("--notch-depth", type=float, default=0.03, help="notch depth from the x = 0 face [m]")
    p.add_argument("--max-strain", type=float, default=3.0, help="final mean strain in units of ε_t")
    args = p.parse_args(argv)
    for axis, n in zip("xyz", args.nodes, strict=True):
        check_int_range(f"nodes ({axis})", n, low=3, high=400)
    check_finite_range("notch-depth", args.notch_depth, low=0.0, high=0.9 * LX, low_open=True)
    check_finite_range("max-strain", args.max_strain, low=0.0, high=50.0, low_open=True)
    params = VMIBParameters()
    rule = get_rule(args.rule)
    hz = LZ / (args.nodes[2] - 1)

    domain = box_mesh(MPI.COMM_WORLD, (LX, LY, LZ), tuple(args.nodes))
    # the notch plane runs through the middle of a cell layer, across the whole width
    depth = args.notch_depth
    notch = rectangle((depth / 2, LY / 2, LZ / 2 + 0.5 * hz * (args.nodes[2] % 2)), (0, 0, 1), (1, 0, 0),
                      depth / 2, 0.6 * LY, name="notch")
    epm = ElementPartition(domain, ContactParameters(), flaws=[notch], grow=True)
    law = VMIB(params, rule, max_new_broken=args.max_new_broken)
    total = args.max_strain * params.eps_t * LZ
    scene = Scene(domain, law,
                  fixed=[Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))],
                  driven=[Displacement(Face("zmax"), 2, total)],
                  solver_options=solver_options(args), epm=epm, name="demo_notched_tension")
    log0(domain.comm, f"demo: {domain.topology.index_map(3).size_global} tets, rule {rule.name} "
                      f"({rule.num_directions} directions), {domain.comm.size} rank(s)")
    run = Run(scene, args.out, stepper_options(args), fields=[scene.u, law.history.integrity],
              observables={"displacement": lambda: scene.boundary.values[0].value.item(),
                           "force": lambda: scene.reactions()[0],
                           "broken_cells": lambda: broken_cells(law),
                           "cut_cells": epm.cells.count, "crack_area": epm.cells.area},
              parameters=vars(args) | {"E": params.E, "nu": params.nu, "eps_t": params.eps_t,
                                       "eps_c": params.eps_c, "c": params.c, "n": params.n},
              load_scale=total, load_name="displacement",
              checkpoint_every=args.checkpoint_every, restart=args.restart)
    code = run.execute(extra_summary=lambda: {"peak_force": float(np.max(run.column("force"), initial=0.0))})
    figures(run, law, domain)
    return code


def broken_cells(law: VMIB) -> int:
    """Owned cells whose bond integrity fell below one half (global count)."""
    n = law.history.n_owned
    return int(law.history.comm.allreduce(int(np.count_nonzero(law.history.integrity.x.array[:n] < 0.5))))


def figures(run: Run, law: VMIB, domain) -> None:
    """Load–displacement PNG, the damaged region (integrity < 0.9) and the crack surface."""
    values = law.history.integrity.x.array
    gathered = gather_cells(domain, values < 0.9, 1.0 - values)
    if domain.comm.rank != 0:
        return
    d, f = run.column("displacement"), run.column("force")
    plot_curve(run.output.dir / "load_displacement.png", 1e6 * d, 1e-3 * f, "top displacement [µm]",
               "reaction force [kN]", "VMIB notched block in tension", run.column("unstable") > 0)
    coords, damage = gathered
    bounds = np.array([[0, 0, 0], [LX, LY, LZ]])
    render_cells(run.output.dir / "damage.png", coords, damage, bounds,
                 "bond damage 1 − integrity (cells > 0.1)", "damage")
    render_cracks(run.output.dir / "cracks.png", run.crack_polygons, bounds,
                  f"crack surface: notch + grown ({len(run.crack_polygons)} cut cells)")


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
