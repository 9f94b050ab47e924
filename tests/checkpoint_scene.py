"""Tiny scene for tests/test_checkpoint.py: damage law with a Weibull tensile strength and EPM growth on
a 3×3×5-node box pulled along z in 10 steps, run through `Run` with the shared CLI options.

    python3 tests/checkpoint_scene.py --out DIR [--checkpoint-every K] [--restart DIR] [--control C]

The final state (every stateful part of the run) is written with rockfrac_fx.checkpoint to DIR/final
(keyed by original node and cell indices, so runs on different rank counts compare directly). With
ROCKFRAC_TEST_KILL_AFTER_STEP=N rank 0 kills itself with SIGKILL right after the checkpoint of step N
is written (a crash, for the test only).
"""

import os
import signal
import sys
from pathlib import Path

from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx import checkpoint
from rockfrac_fx.case import add_path_arguments
from rockfrac_fx.cli import Parser, add_common_arguments, solver_options, stepper_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.heterogeneity import weibull_field
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.damage import Damage, DamageParameters
from rockfrac_fx.run import Run
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import run_cli

SEED, SHAPE = 3, 4.0


def main(argv: list[str]) -> int:
    p = Parser()
    add_common_arguments(p, out="results/checkpoint_scene", rule=None, steps=10)
    add_path_arguments(p, control="displacement", end_force=0.0)   # dissipation: event control
    args = p.parse_args(argv)
    P = DamageParameters()
    domain = box_mesh(MPI.COMM_WORLD, (1.0, 1.0, 2.0), (3, 3, 5))
    law = Damage(DamageParameters(sigma_t=weibull_field(domain, P.sigma_t, SHAPE, seed=SEED)))
    epm = ElementPartition(domain, ContactParameters(), grow=True)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    total = 2 * 2.5 * P.sigma_t / P.E
    scene = Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, total)],
                  solver_options=solver_options(args), epm=epm, name="checkpoint_scene")
    run = Run(scene, args.out, stepper_options(args, path=True), fields=[scene.u, law.D],
              observables={"force": lambda: scene.reactions()[0], "cut_cells": epm.cells.count},
              parameters=vars(args) | {"seed": SEED, "weibull_shape": SHAPE}, load_scale=total,
              checkpoint_every=args.checkpoint_every, restart=args.restart)
    kill_after = int(os.environ.get("ROCKFRAC_TEST_KILL_AFTER_STEP", "0"))
    if kill_after:
        record = run.stepper.on_step

        def record_then_kill(rec):
            record(rec)   # history row, fields, summary, checkpoint
            if rec.step == kill_after:
                domain.comm.barrier()
                if domain.comm.rank == 0:
                    os.kill(os.getpid(), signal.SIGKILL)

        run.stepper.on_step = record_then_kill
    code = run.execute()
    checkpoint.save(run.parts, scene.space, Path(args.out) / "final", {}, step=run.stepper.step)
    return code


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
