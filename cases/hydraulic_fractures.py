"""Paper case 4: three parallel transverse hydraulic fractures from a horizontal well (VMIB + EPM + pressure).

Scene (paper, Figs. 11–12; Table 1 rock and contact): a block meshed by 30 × 44 × 30 nodes, 5 tets per
grid cell (180,815 tets), the well along y. Three fractures normal to the well are pressurised by the
fluid pumped into them, Δp = 75 kPa per step for 142 steps (10.65 MPa). The well itself is small and
neglected. The paper's text gives neither the dimensions nor the fracture sizes; ours:
- the block is 1 × 1.5 × 1 m (cells ≈ 34 mm cubes at the paper's nodes), the well axis x = z = 0.5 m;
- the fractures are discs of radius 0.15 m centred on the well at y = 0.75 m and 0.75 ± 0.2 m;
- the block is a piece of a larger rock mass: every face is on rollers (no normal displacement).
Scene and mesh are then invariant under the half-turn about the vertical axis through the centre when
nx + ny is even (the paper's 30 + 44 is), which maps one outer fracture onto the other.
Expected (the paper): the outer fractures open and grow faster than the middle one, which the pressure
in its neighbours confines (stress shadow); at high pressure the rock between them fails in compression.
New cuts that touch a pressurised crack are pressurised too: the fluid follows the crack.
Breakdown: under pressure control (the paper's, the default) a pressurised crack grows unstably once
its tips soften through: the stepper finds no equilibrium beyond the peak pressure and the run stops
there (exit 3, the last converged state kept). `--control volume` injects a fluid volume per step
instead (`--volume-step`; all fractures share one pressure, an unknown: `rockfrac_fx.injection`): the
pressure rises to the breakdown, drops as the cracks grow, and the fractures propagate at a lower
pressure, in saw teeth (docs/hydraulic_controls.md, docs/case_hydraulic_fractures.md).
`--control dissipation` steps the pressure as pressure control does until a step dissipates, then
prescribes the energy each step dissipates, the pressure an unknown (`rockfrac_fx.path`, the work pair
(p, V)): it follows the breakdown where both the pressure and the injected volume fall (`--end-force`
ends it once the pressure has fallen below that fraction of its peak). A near-zero
stiffness mode of the cut cells (compliance dV/dp above 1e3 × the elastic one) is flagged
(summary.json `mechanism`, the `compliance_growth` column, a warning): the states beyond it are not
physical.
history.csv records, per fracture (lower/middle/upper in y), the opening volume, the crack area and
the number of softening uncut cells (bond integrity < 0.9) in its slab of the block (half-way to the
neighbours); with volume control also the pressure and the compliance growth.

    make hydraulic-fractures   # bin/fx mpirun -n 2 python3 cases/hydraulic_fractures.py
    make hydraulic-fractures ARGS="--control volume --volume-step 2e-7"
    make hydraulic-fractures ARGS="--control dissipation"
"""

import argparse
import math
import sys

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from meshes.box import box_mesh, grid_spacing, mid_layer
from rockfrac_fx import compat
from rockfrac_fx.case import (
    END_FORCE,
    Curve,
    add_contact_arguments,
    add_end_force_argument,
    add_vmib_arguments,
    case_parser,
    contact,
    damaged_cells,
    run_case,
    vmib_law,
)
from rockfrac_fx.cli import checked, solver_options
from rockfrac_fx.epm.flaws import disc
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Face, Fixed
from rockfrac_fx.run import log0
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import (
    STRESS_RANGE,
    STRESS_WHY,
    ParameterError,
    check_choice,
    check_finite_range,
    check_stress,
    interval,
    run_cli,
)

LX, LY, LZ = 1.0, 1.5, 1.0
NAMES = ("lower", "middle", "upper")
CONTROLS = ("pressure", "volume", "dissipation")
PRESSURE_STEP, VOLUME_STEP = 75e3, 2e-7      # the defaults of --pressure-step and --volume-step


def parser() -> argparse.ArgumentParser:
    p = case_parser(__doc__, out="results/hydraulic_fractures", steps=142, nodes=(30, 44, 30))
    checked(p, "--pressure-step", type=float, default=None, check=lambda v: check_stress("pressure-step", v),
            help=f"with --control pressure or dissipation: fluid pressure added per step [Pa], in "
                 f"{interval(*STRESS_RANGE)} "
                 f"and steps × pressure-step at most {STRESS_RANGE[1]:g}: {STRESS_WHY}; unset: "
                 f"{PRESSURE_STEP:g}, the paper's")
    checked(p, "--radius", type=float, default=0.15,
            check=lambda v: check_finite_range("radius", v, low=0.0, high=0.45, low_open=True),
            help="fracture radius [m], in (0, 0.45], at least two cells and its edge at least half a cell "
                 "from the x and z faces")
    checked(p, "--spacing", type=float, default=0.2,
            check=lambda v: check_finite_range("spacing", v, low=0.0, high=0.7, low_open=True),
            help="distance between neighbouring fractures along the well [m], in (0, 0.7], at least two "
                 "cell layers, the outer fractures at least a cell layer inside the y faces")
    checked(p, "--control", default="pressure", check=lambda v: check_choice("control", v, CONTROLS),
            help="what the steps prescribe: pressure (the fluid pressure, as the paper), volume (the "
                 "injected fluid volume; the pressure is then an unknown, so the run follows its drop at "
                 "breakdown) or dissipation (the pressure until the rock dissipates, then the energy "
                 "each step dissipates, the pressure an unknown: the run follows the breakdown where "
                 "pressure and volume both fall)")
    add_end_force_argument(p, None, "the pressure", "the final pressure (or --max-steps)")
    checked(p, "--volume-step", type=float, default=None,
            check=lambda v: check_finite_range("volume-step", v, low=0.0, high=1.0, low_open=True),
            help="with --control volume: fluid volume injected per step into all fractures together [m³], "
                 f"in (0, 1]; unset: {VOLUME_STEP:g}")
    add_contact_arguments(p)
    add_vmib_arguments(p, paper_band=LY / 43)
    p.after_parse(check_control)
    return p


def build(args: argparse.Namespace, comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    planes = fracture_planes(args.nodes, args.radius, args.spacing)
    domain = box_mesh(comm, (LX, LY, LZ), tuple(args.nodes))
    flaws = [disc((LX / 2, y, LZ / 2), (0, 1, 0), args.radius, axis=(1, 0, 0), pressurised=True, name=name)
             for y, name in zip(planes, NAMES, strict=True)]
    by_volume = args.control == "volume"
    total = args.steps * (args.volume_step if by_volume else args.pressure_step)
    epm = ElementPartition(domain, contact(args), flaws=flaws, pressure=0.0 if by_volume else total,
                           grow=True)
    rollers = [Fixed(Face(f"{axis}{end}"), (i,)) for i, axis in enumerate("xyz") for end in ("min", "max")]
    return Scene(domain, vmib_law(args), fixed=rollers, driven=[], solver_options=solver_options(args),
                 epm=epm, name="hydraulic_fractures", injected_volume=total if by_volume else None,
                 pressure_path=args.control == "dissipation")


def main(argv: list[str]) -> int:
    args = parser().parse_args(argv)
    scene = build(args)
    domain, epm = scene.domain, scene.epm
    planes = fracture_planes(args.nodes, args.radius, args.spacing)
    total_volume = epm.opening_volume(scene.u, scene.dx)
    observables = {"volume_total": lambda: compat.assemble_scalar(total_volume, domain.comm)}
    for name, region in zip(NAMES, slabs(domain, planes), strict=True):
        volume = epm.opening_volume(scene.u, scene.dx, region=region)
        observables[f"volume_{name}"] = lambda f=volume: compat.assemble_scalar(f, domain.comm)
        observables[f"area_{name}"] = lambda r=region: region_area(epm, r)
        observables[f"damaged_{name}"] = lambda r=region: damaged_cells(scene, within=r)
    if args.control != "pressure":
        curve = Curve(x="volume_total", y="pressure", xlabel="injected fluid volume [cm³]",
                      ylabel="fluid pressure [MPa]", x_scale=1e6, y_scale=1e-6)
    else:
        curve = Curve(x="pressure", y="volume_middle", xlabel="fluid pressure [MPa]",
                      ylabel="middle fracture opening volume [cm³]", x_scale=1e-6, y_scale=1e6)
    control = scene.volume_control
    if control is not None:
        observables["compliance_growth"] = lambda: control.compliance_growth
    code = run_case(scene, args, title="three hydraulic fractures",
                    load_name="volume" if args.control == "volume" else "pressure", curve=curve,
                    observables=observables, parameters={"fracture_planes_y": planes},
                    extra_summary=lambda marks: {"mechanism": control.mechanism} if control else {})
    if control is not None and control.mechanism is not None:
        log0(domain.comm, "warning: from an injected volume of {volume:.4g} m³ (pressure {pressure:.4g} Pa) "
                          "the injection compliance is {compliance_growth:.3g} × the elastic one: the cut "
                          "cells opened a mechanism; the states beyond are not physical"
                          .format(**control.mechanism))
    return code


def check_control(args: argparse.Namespace) -> None:
    """A step option of another control would be silently ignored: refuse it. Then the unset step
    options take their defaults (both, as before: summary.json and restarts compare them), and under
    dissipation control the unset --end-force its default."""
    unused = {"pressure": [("volume-step", args.volume_step, "volume"),
                           ("end-force", args.end_force, "dissipation")],
              "volume": [("pressure-step", args.pressure_step, "pressure or dissipation"),
                         ("end-force", args.end_force, "dissipation")],
              "dissipation": [("volume-step", args.volume_step, "volume")]}
    for option, value, used_by in unused[args.control]:
        if value is not None:
            raise ParameterError(f"{option} = {value!r}: --control {args.control} does not use it (it is "
                                 f"for --control {used_by})")
    args.pressure_step = PRESSURE_STEP if args.pressure_step is None else args.pressure_step
    args.volume_step = VOLUME_STEP if args.volume_step is None else args.volume_step
    if args.control == "dissipation" and args.end_force is None:
        args.end_force = END_FORCE      # unset elsewhere: the other controls' parameters stay as they were
    if args.control != "volume":
        final = args.steps * args.pressure_step
        if final > STRESS_RANGE[1]:
            raise ParameterError(f"pressure-step = {args.pressure_step!r}, steps = {args.steps}: the final "
                                 f"pressure steps × pressure-step = {final:g} Pa must be in "
                                 f"{interval(*STRESS_RANGE)} Pa: {STRESS_WHY}")


def fracture_planes(nodes, radius: float, spacing: float) -> list[float]:
    """The fracture planes y (mid-layer) of the options, checked against the mesh: the fractures at least
    two cell layers apart and the outer ones at least one cell layer inside the y faces (rollers; else
    their cut cells touch the face), the discs at least two cells across and their edge at least half a
    cell from the x and z faces (the rule of cases/elliptical_crack.py). Where no radius or no spacing
    could pass on this mesh, the nodes are named."""
    hx, hy, hz = grid_spacing((LX, LY, LZ), nodes)
    h = max(hx, hz)
    # radius ≥ 2h and radius + h/2 ≤ L/2 (L = LX = LZ) need h ≤ L/5
    if 2.5 * h > min(LX, LZ) / 2:
        fewest = math.ceil(1 + 5 * max(LX, LZ) / min(LX, LZ))
        raise ParameterError(f"nodes (x, z) = {nodes[0]}, {nodes[2]}: cells of {h:.4g} m leave no "
                             "fracture radius two cells across with its edge half a cell inside the x and z "
                             f"faces; use at least {fewest} nodes along x and z")
    if radius < 2 * h:
        raise ParameterError(f"radius = {radius}: under two cells ({2 * h:.4g} m) across; use radius ≥ "
                             f"{_up(2 * h)} m or more nodes along x and z")
    largest = min(LX / 2 - hx / 2, LZ / 2 - hz / 2)
    if radius > largest:
        edge = min(LX, LZ) / 2 - radius
        raise ParameterError(f"radius = {radius}: the disc's edge is {edge:.4g} m from the x and z faces "
                             f"(rollers), within half a cell ({h / 2:.4g} m); use radius ≤ "
                             f"{_down(largest)} m or more nodes along x and z")
    # two layers between neighbours and the outer planes (mid-layers, ≥ 1.5 hy from the faces) a layer
    # inside: the middle plane is within hy/2 of LY/2, so 1.5 hy + 2 hy ≤ LY/2 + hy/2, i.e. hy ≤ LY/6
    if 6 * hy > LY:
        raise ParameterError(f"nodes (y) = {nodes[1]}: cell layers of {hy:.4g} m leave no spacing with the "
                             "fractures two layers apart and the outer ones a layer inside the y faces; use "
                             "at least 7 nodes along y")
    planes = [mid_layer(LY / 2 + k * spacing, hy) for k in (-1, 0, 1)]
    if min(np.diff(planes)) < 2 * hy:
        raise ParameterError(f"spacing = {spacing}: fractures less than two cell layers "
                             f"({2 * hy:.4g} m) apart; use a larger spacing or more nodes along y")
    if min(planes[0], LY - planes[2]) < hy:
        raise ParameterError(f"spacing = {spacing}: the outer fractures (y = {planes[0]:.4g} and "
                             f"{planes[2]:.4g} m) lie in the cell layers at the y faces (rollers), within "
                             f"one cell ({hy:.4g} m) of them; use spacing ≤ {_down(LY / 2 - hy - 1e-9)} m "
                             "or more nodes along y")
    return planes


def _down(x: float) -> str:
    """x rounded down to 4 decimals, as a bound to suggest (rounding up could suggest a refused value)."""
    return f"{math.floor(x * 1e4) / 1e4:g}"


def _up(x: float) -> str:
    return f"{math.ceil(x * 1e4) / 1e4:g}"


def slabs(domain, planes: list[float]) -> list[fem.Function]:
    """DG0 0/1 fields: the cells whose centroid is nearer to fracture plane i than to the others. Whole
    layers of centroids lie half-way between two planes: they go to the plane nearer the block's middle,
    so the slabs keep the scene's mirror symmetry."""
    y = compat.cell_vertex_coordinates(domain).mean(axis=1)[:, 1]
    planes = np.asarray(planes)
    distance = np.round(np.abs(y[:, None] - planes[None, :]), 12)          # exact ties stay ties
    nearest = np.argmin(distance + 1e-9 * np.abs(planes - LY / 2)[None, :], axis=1)
    regions = []
    for i in range(len(planes)):
        region = fem.Function(compat.dg0_space(domain), name=f"slab_{i}")
        region.x.array[:] = nearest == i
        regions.append(region)
    return regions


def region_area(epm: ElementPartition, region: fem.Function) -> float:
    """Global crack area of the cut cells in `region`."""
    part = epm.cells.partition
    return float(epm.domain.comm.allreduce(float(np.sum(part.area * region.x.array[part.cells]))))


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
