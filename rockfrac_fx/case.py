"""What every case script shares around its scene: options, standard observables, the run, figures.

A case script builds only its scene (mesh, flaws, material, loading) and hands it to `run_case`:

    args = case_parser(__doc__, out="results/two_cracks", steps=120, nodes=(12, 24, 34)).parse_args(argv)
    ...                                   # mesh, flaws, law, scene
    return run_case(scene, args, title="two horizontal cracks")

`run_case` records per step the load, the reaction of the first driven face (if any), the damaged
cells, the cut cells and the crack area (plus the case's own observables), writes history.csv, the
fields (displacement and the damage measure, VTX), the crack surfaces (cracks.pvd), summary.json and
three PNG figures: the load curve, the damaged cells and the crack surface.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from dolfinx import fem

from rockfrac_fx import compat
from rockfrac_fx.cli import Parser, add_common_arguments, checked, stepper_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.heterogeneity import weibull_field
from rockfrac_fx.loading import Face, Fixed, bounding_box
from rockfrac_fx.materials.damage import Damage, DamageParameters
from rockfrac_fx.materials.vmib import (
    ASSEMBLIES,
    BAND_ONSET,
    DEFAULT_ASSEMBLY,
    MAX_BAND_ONSET,
    MAX_TRANSITION,
    VMIB,
    VMIBParameters,
    separation_energy,
)
from rockfrac_fx.output import gather_cells, plot_curve, render_cells, render_cracks
from rockfrac_fx.run import Run, log0
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.stepping import CONTROLS
from rockfrac_fx.validate import check_choice, check_finite_range, check_int_range

MAX_NODES = 400


def check_nodes(values: list[int]) -> list[int]:
    for axis, n in zip("xyz", values, strict=True):
        check_int_range(f"nodes ({axis})", n, low=3, high=MAX_NODES)
    return values


def case_parser(doc: str, out: str, steps: int, rule: str | None = "bazant-oh-21",
                nodes: tuple[int, int, int] | None = None) -> Parser:
    """The common options (rockfrac_fx.cli) and, for box meshes, `--nodes nx ny nz` (paper's default)."""
    p = Parser(description=doc.split("\n\n")[0])
    add_common_arguments(p, out=out, rule=rule, steps=steps)
    if nodes is not None:
        checked(p, "--nodes", type=int, nargs=3, default=list(nodes), check=check_nodes,
                help=f"grid nodes nx ny nz (5 tets per grid cell), each in [3, {MAX_NODES}]; the paper's "
                     "cases default to the paper's mesh")
    return p


END_FORCE = 0.01     # the default of --end-force


def add_path_arguments(p: argparse.ArgumentParser, control: str = "dissipation", end_force: float = END_FORCE,
                       events: bool = False) -> None:
    """`--control` and `--end-force` of a displacement-driven case (read by cli.stepper_options); with
    `events` (a damage case) also `--event-group` and `--damage-change-tol` (read by `damage_law`)."""
    checked(p, "--control", default=control, check=lambda v: check_choice("control", v, CONTROLS),
            help="how the steps follow the load path: displacement (each step adds 1/steps of the "
                 "imposed displacement; past a snap-back it can only cut back, break cells explicitly or "
                 "jump) or dissipation (from the first dissipating steps on each step dissipates a "
                 "prescribed energy and the imposed displacement is an unknown: the snap-back branch "
                 "is traced; for the damage law, event control: each step scales the load to the next "
                 "cell's onset)")
    add_end_force_argument(p, end_force, "the reaction", "the full imposed displacement")
    if events:
        checked(p, "--event-group", type=float, default=Damage.EVENT_GROUP,
                check=lambda v: check_finite_range("event-group", v, low=0.0, high=1.0),
                help="event control: the cells whose onsets lie within this relative load of the next "
                     "one start with it, in [0, 1]; larger: fewer steps, onsets less exact "
                     "(docs/design.md §8)")
        checked(p, "--damage-change-tol", type=float, default=Damage.CHANGE_TOL,
                check=lambda v: check_finite_range("damage-change-tol", v, low=0.0, high=1.0, low_open=True),
                help="a commit that raises a cell's damage by more than this re-solves the same load, in "
                     "(0, 1]; larger: fewer re-solves per step, the damage of a step less consistent with "
                     "its strain (docs/design.md §8)")


def add_end_force_argument(p: argparse.ArgumentParser, default: float | None, load: str, full: str) -> None:
    """`--end-force` (read by cli.stepper_options): where dissipation control ends a run whose `load`
    falls; `full`: where it ends otherwise."""
    checked(p, "--end-force", type=float, default=default,
            check=lambda v: check_finite_range("end-force", v, low=0.0, high=1.0, high_open=True),
            help=f"end the run (exit 0, summary.json end = separated) once {load} has fallen below this "
                 f"fraction of its peak, in [0, 1); 0: run to {full}"
                 + (f"; unset: {END_FORCE}" if default is None else ""))


PLATENS = ("rollers", "clamped")   # the end conditions of a specimen loaded through its z faces


def add_platens_argument(p: argparse.ArgumentParser, rollers: str) -> None:
    """`--platens`: how a specimen loaded through its two z faces is held there. "rollers" (the
    default): the faces hold u_z only and `rollers` says which nodes remove the rigid motions;
    "clamped": the faces hold u_x and u_y too (bonded rigid platens: no rigid motion of either end,
    and no sliding of one end against the other once the specimen is cut through)."""
    checked(p, "--platens", default=PLATENS[0], check=lambda v: check_choice("platens", v, PLATENS),
            help=f"end conditions, one of {', '.join(PLATENS)}: rollers (frictionless platens; {rollers}) "
                 "or clamped (the z faces held in x and y too)")


def end_supports(platens: str, pins: list[Fixed]) -> list[Fixed]:
    """The supports of `--platens` (one of PLATENS, checked by its parser): "clamped" holds the
    bottom face in x, y and z and the top face in x and y (its u_z is the driven load); "rollers"
    holds the bottom face in z and leaves the rigid motions to `pins` (nodes held in x and/or y)."""
    if platens == "clamped":
        return [Fixed(Face("zmin"), (0, 1, 2)), Fixed(Face("zmax"), (0, 1))]
    return [Fixed(Face("zmin"), (2,)), *pins]


def add_contact_arguments(p: argparse.ArgumentParser, residual_bulk: float = ContactParameters.residual_bulk
                          ) -> None:
    """`--friction` and `--residual-bulk`: the element partition's contact knobs (read by `contact`)."""
    checked(p, "--friction", type=float, default=None,
            check=lambda v: check_finite_range("friction", v, low=0.0, high=10.0),
            help="Coulomb friction coefficient of closed crack faces, in [0, 10]; without it, shear goes "
                 "through the paper's K_s = 1e-8 GPa (nearly frictionless)")
    checked(p, "--residual-bulk", type=float, default=residual_bulk,
            check=lambda v: check_finite_range("residual-bulk", v, low=1e-8, high=0.1),
            help="bulk stiffness factor of a cut cell, in [1e-8, 0.1]: small is faithful (the crack carries "
                 "only contact), larger keeps Newton converging when many cut cells cluster")


PAPER = "paper"


def add_vmib_arguments(p: Parser, paper_band: float) -> None:
    """`--cut-integrity` (when a VMIB cell becomes crack), `--fracture-energy` (the crack band: a
    number [J/m²], or `paper`: the energy per unit crack area the paper's law dissipates in a band one
    cell of the paper's mesh wide, `paper_band` [m] across the expected crack), `--band-onset` and
    `--vmib-assembly` and `--eps-b-transition`.
    The law checks them (VMIB, built by `vmib_law` once the command line is parsed, before any mesh)."""
    p.add_argument("--cut-integrity", type=float, default=0.01,
                   help="cut a VMIB cell once its worst bond's integrity falls to this, in (0, 1): 0.01 "
                        "fully softened; exp(-1/n) (0.7788 for n = 4) at the bond's peak: the crack takes "
                        "over before the cell softens, robust where softening cells stall Newton")
    p.add_argument("--fracture-energy", type=lambda v: v if v.strip().lower() == PAPER else float(v),
                   default=None,
                   help="crack band: the energy G_f [J/m²] a crack dissipates per unit area on any mesh "
                        "(each cell's bonds soften past their peak over a strain stretched by its size; "
                        f"docs/design.md §3), or {PAPER}: what the paper's law dissipates on the paper's "
                        f"mesh ({paper_band:.4g} m across the crack); default: off, the paper's law")
    add_band_onset_argument(p)
    add_assembly_argument(p)
    p.add_argument("--eps-b-transition", type=float, default=VMIBParameters.eps_b_transition,
                   help="width, in units of eps_t, of the compressive bond strain over which a bond's "
                        f"strain scale passes from eps_t to eps_c, in [0, {MAX_TRANSITION:g}]; default 0: "
                        "the paper's switch at eps_n = 0, where a sheared bond's integrity jumps and Newton "
                        "can stall (docs/design.md §3)")

    def resolve(args: argparse.Namespace) -> None:
        if args.fracture_energy == PAPER:
            q = VMIBParameters()
            args.fracture_energy = separation_energy(q.E, q.nu, q.eps_t, q.c, q.n) * paper_band
        vmib_law(args)

    p.after_parse(resolve)


def add_band_onset_argument(p: argparse.ArgumentParser) -> None:
    """`--band-onset`, read by `vmib_law` (or by a case that builds its VMIB itself; VMIB checks it)."""
    p.add_argument("--band-onset", type=float, default=BAND_ONSET,
                   help="crack band: where on each bond's branch past its peak the stretch starts, as the "
                        f"bond's log-slope m in [1, {MAX_BAND_ONSET:g}] (1: at the peak; default "
                        f"{BAND_ONSET:g}: bonds keep the paper's branch until their cell's stress has "
                        "peaked, docs/design.md §3)")


def add_assembly_argument(p: argparse.ArgumentParser) -> None:
    """`--vmib-assembly`, read by `vmib_law` (or by a case that builds its VMIB itself; VMIB checks it)."""
    p.add_argument("--vmib-assembly", default=DEFAULT_ASSEMBLY,
                   help=f"one of {', '.join(ASSEMBLIES)}: expression evaluates the stress and its tangent "
                        "once per cell and the forms read them (faster, same answers); form expands the "
                        "sphere sum inside every element tensor (the reference; docs/vmib_assembly.md)")


def vmib_law(args: argparse.Namespace, params: VMIBParameters | None = None) -> VMIB:
    """The VMIB law of a case: `params` (default: the paper's Table 1 rock) with the options --rule,
    --max-new-broken, --cut-integrity, --fracture-energy, --band-onset, --vmib-assembly and
    --eps-b-transition (which replaces the one of `params`)."""
    params = replace(params or VMIBParameters(), eps_b_transition=args.eps_b_transition)
    return VMIB(params, get_rule(args.rule), max_new_broken=args.max_new_broken,
                cut_integrity=args.cut_integrity, fracture_energy=args.fracture_energy,
                band_onset=args.band_onset, assembly=args.vmib_assembly)


def damage_law(domain, args: argparse.Namespace, **uniform) -> Damage:
    """The damage law of a case: `uniform` parameters over the defaults, the Weibull fields of
    `add_weibull_arguments` (`damage_parameters`), --max-new-broken, --event-group and
    --damage-change-tol."""
    return Damage(damage_parameters(domain, args, **uniform), max_new_damaged=args.max_new_broken,
                  change_tol=args.damage_change_tol, event_group=args.event_group)


def contact(args: argparse.Namespace) -> ContactParameters:
    """Table 1 contact with the options of `add_contact_arguments`."""
    return ContactParameters(friction=args.friction, residual_bulk=args.residual_bulk)


MAX_WEIBULL_SHAPE = 1e4


HOMOGENEOUS = "none"


def weibull_shape(text: str) -> float | None:
    """The value of --weibull-E / --weibull-strength: a number, or `none` (homogeneous) as None."""
    return None if text.strip().lower() == HOMOGENEOUS else float(text)


def add_weibull_arguments(p: argparse.ArgumentParser, stiffness: float | None,
                          strength: float | None) -> None:
    """`--weibull-E`, `--weibull-strength` (Weibull shapes a; `none`, stored as None: homogeneous) and
    their seeds, read by `damage_parameters`."""
    for option, default, what in (("weibull-E", stiffness, "the stiffness"),
                                  ("weibull-strength", strength, "σ_c and σ_t (one multiplier)")):
        checked(p, f"--{option}", type=weibull_shape, default=default,
                check=lambda v, o=option: None if v is None else check_finite_range(
                    o, v, low=1.0, high=MAX_WEIBULL_SHAPE, hint=f", or {HOMOGENEOUS} (homogeneous)"),
                help=f"Weibull shape a of {what}, in [1, {MAX_WEIBULL_SHAPE:g}] (large: nearly uniform), or "
                     f"{HOMOGENEOUS}: homogeneous (the mean value in every cell)")
    checked(p, "--seed-E", type=int, default=1, check=lambda v: check_int_range("seed-E", v, low=0),
            help="random seed of the stiffness field")
    checked(p, "--seed-strength", type=int, default=2,
            check=lambda v: check_int_range("seed-strength", v, low=0),
            help="random seed of the strength field (give it another seed than --seed-E)")


def damage_parameters(domain, args: argparse.Namespace, **uniform) -> DamageParameters:
    """DamageParameters of `uniform` (over the defaults) with the Weibull fields of
    `add_weibull_arguments`: E of mean E; σ_c and σ_t times one strength multiplier of mean 1 (a weak
    cell is weak in both). Keyed by original cell index: the same rock on any number of ranks."""
    p = DamageParameters(**uniform)
    fields = {}
    if args.weibull_E is not None:
        fields["E"] = weibull_field(domain, p.E, args.weibull_E, seed=args.seed_E, name="E")
    if args.weibull_strength is not None:
        m = weibull_field(domain, 1.0, args.weibull_strength, seed=args.seed_strength, name="strength")
        for name in ("sigma_c", "sigma_t"):
            fields[name] = m.copy()
            fields[name].x.array[:] *= getattr(p, name)
    return replace(p, **fields) if fields else p


def damaged_cells(scene: Scene, threshold: float = 0.1, within: fem.Function | None = None) -> int:
    """Global number of owned cells whose damage measure exceeds `threshold` (default 0.1, as in the
    damage figure: VMIB bond integrity below 0.9, softening has begun), among the cells where the
    DG0 0/1 field `within` is 1, and not cut (a cut cell is crack: its strain carries the opening or
    slip and its damage no longer means anything)."""
    n = compat.owned_cells(scene.domain)
    damaged = scene.material.damage()[:n] > threshold
    if within is not None:
        damaged &= within.x.array[:n] > 0.5
    if scene.epm is not None:
        damaged &= ~scene.epm.cells.mask[:n]
    return int(scene.domain.comm.allreduce(int(np.count_nonzero(damaged))))


@dataclass(frozen=True)
class Curve:
    """The load curve figure: history columns and the factors that turn them into the plotted units."""
    x: str = "displacement"
    y: str = "force"
    xlabel: str = "top displacement [mm]"
    ylabel: str = "reaction force [kN]"
    x_scale: float = 1e3
    y_scale: float = 1e-3


def run_case(scene: Scene, args: argparse.Namespace, *, title: str, load_name: str = "displacement",
             curve: Curve = Curve(),
             observables: dict[str, Callable[[], float]] | None = None, parameters: dict | None = None,
             extra_summary: Callable[[dict], dict] | None = None) -> int:
    """Step the scene to the full load with the standard observables and outputs; the exit code.

    summary.json gets, besides Run's entries, the milestones `first_damage` (first step with an uncut
    cell of damage measure > 0.1, the `damaged_cells` column), `first_growth` (first step cutting cells
    beyond the flaws) and `peak` (largest |force|),
    each {step, load, force} or None, and `peak_force`; `extra_summary(milestones)` adds the case's own."""
    domain, epm = scene.domain, scene.epm
    standard: dict[str, Callable[[], float]] = {}
    if epm is not None and epm.pressure is not None:
        standard["pressure"] = lambda: float(epm.pressure.value)
    if scene.boundary.values:
        standard[load_name] = lambda: scene.boundary.values[0].value.item()
        standard["force"] = lambda: scene.reactions()[0]
    if scene.material.damage is not None:
        standard["damaged_cells"] = lambda: damaged_cells(scene)
    initial_cut = 0
    if epm is not None:
        standard |= {"cut_cells": epm.cells.count, "crack_area": epm.cells.area}
        initial_cut = epm.cells.count()
    fields = [scene.u] + ([scene.material.output] if scene.material.output is not None else [])
    log0(domain.comm, f"{scene.name}: {domain.topology.index_map(3).size_global} tets, "
                      f"{initial_cut} cells cut by flaws, {domain.comm.size} rank(s)")
    run = Run(scene, args.out, stepper_options(args, path=scene.path is not None), fields=fields,
              observables=standard | (observables or {}),
              parameters=vars(args) | scene.material.parameters | (parameters or {}),
              load_scale=scene.total_load, load_name=load_name,
              checkpoint_every=args.checkpoint_every, restart=args.restart)

    def summary() -> dict:
        marks = milestones(run, load_name, initial_cut if epm is not None else None)
        return marks | (extra_summary(marks) if extra_summary is not None else {})

    code = run.execute(max_steps=args.max_steps, extra_summary=summary)
    figures(run, title, curve)
    return code


def milestones(run: Run, load_name: str, initial_cut: int | None) -> dict:
    """First damage, first growth (initial_cut: cells cut by the flaws; None: no partition) and the peak
    of the recorded steps, each {step, load, force} (None: not reached)."""
    columns = {name: run.column(name) for name in ("step", "load")}
    force = np.abs(run.column("force")) if "force" in run.observables else None

    def at(mask: np.ndarray) -> dict | None:
        if not mask.any():
            return None
        i = int(np.argmax(mask))
        mark = {"step": int(columns["step"][i]), load_name: float(columns["load"][i])}
        return mark | ({"force": float(force[i])} if force is not None else {})

    marks = {}
    if "damaged_cells" in run.observables:
        marks["first_damage"] = at(run.column("damaged_cells") > 0)
    if initial_cut is not None:
        marks["first_growth"] = at(run.column("cut_cells") > initial_cut)
    if force is not None:
        marks["peak"] = at(force == force.max()) if len(force) else None
        marks["peak_force"] = float(force.max(initial=0.0))
    return marks


def figures(run: Run, title: str, curve: Curve) -> None:
    """load_curve.png, damage.png (cells with damage > 0.1, where the law has a damage measure) and
    cracks.png in the run's directory."""
    domain = run.scene.domain
    measure = run.scene.material.damage
    gathered = gather_cells(domain, measure() > 0.1, measure()) if measure is not None else None
    lo, hi = bounding_box(domain)
    if domain.comm.rank != 0:
        return
    out = run.output.dir
    x, y = curve.x_scale * run.column(curve.x), curve.y_scale * run.column(curve.y)
    plot_curve(out / "load_curve.png", x, y, curve.xlabel, curve.ylabel, title, run.column("unstable") > 0)
    bounds = np.array([lo, hi])
    if gathered is not None:
        render_cells(out / "damage.png", *gathered, bounds, f"{title}: damage (cells > 0.1)", "damage")
    if run.crack is not None:
        grown = int(np.count_nonzero(run.crack.cut_step > 0))
        render_cracks(out / "cracks.png", run.crack, bounds,
                      f"{title}: crack surface ({len(run.crack)} cut cells, {grown} grown)")
