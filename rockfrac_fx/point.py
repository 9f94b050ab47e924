"""Material-point driver: one point driven along a strain path with the law the solver uses.

    bin/fx python3 -m rockfrac_fx.point --model vmib --path uniaxial-strain --max-strain 4e-4 --json
    bin/fx python3 -m rockfrac_fx.point --list-rules

The stress is the same UFL expression the finite-element scenes assemble, compiled as a DOLFINx
Expression on a one-cell mesh with the strain as a Constant, so this tests the law users actually run.
Paths (the controlled scalar s goes from 0 to --max-strain in --steps equal increments):

- uniaxial-strain: ε = s e_x⊗e_x; reports σ_xx;
- uniaxial-stress: ε_xx = s, every other stress component zero (Newton on the consistent tangent);
- shear: engineering shear γ_xy = s (ε_xy = s/2), other strains zero; reports σ_xy;
- triaxial-tension: ε = s I (every VMIB bond stretches alike, none shears); reports σ_xx.

Every point also reports `dissipated_energy` [J/m³]: the work ∫σ:dε done so far (trapezoidal) minus the
energy ½ σ:ε the point would return unloading along its secant. With `--fracture-energy G_f` and
`--element-size h` the VMIB bonds' post-peak branch is stretched as in a cell h across (the crack band
of rockfrac_fx.materials.vmib): to full separation under triaxial tension the point dissipates G_f / h.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.cli import Parser, check_rule
from rockfrac_fx.materials import damage, vmib
from rockfrac_fx.sphere import get_rule, rule_table
from rockfrac_fx.validate import ParameterError, check_choice, check_finite_range, check_int_range, run_cli

PATHS = ("uniaxial-strain", "uniaxial-stress", "shear", "triaxial-tension")
# (i, j) of the reported component and of the controlled strain
_CONTROLLED = {"uniaxial-strain": (0, 0), "uniaxial-stress": (0, 0), "shear": (0, 1),
               "triaxial-tension": (0, 0)}
_VOIGT = ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


class PointLaw:
    """A law at one material point: σ(ε) and ∂σ/∂ε from compiled UFL, plus its state update.

    `constants` become fem.Constants (passed to `stress` and `state_update` by name), so changing a
    material parameter through `law.constants[name].value` does not recompile.
    """

    def __init__(self, stress: Callable, constants: dict[str, float] | None = None, state_size: int = 0,
                 state_update: Callable | None = None, numpy_update: Callable | None = None):
        """stress(eps, state, **constants) -> UFL σ; state_update(eps, state, **constants) -> UFL vector.

        numpy_update(eps, committed, **constant values) -> new state, instead of state_update, for laws
        whose history is updated in numpy (damage): it is applied before every evaluation, so σ(ε) is the
        stress of the state reached at ε from the committed one (what the scenes' post-step loop
        converges to), and commit keeps that state.
        """
        if state_update is not None and numpy_update is not None:
            raise ValueError("give state_update (UFL) or numpy_update, not both")
        cells = np.array([[0, 1, 2, 3]], dtype=np.int64)
        points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
        self.domain = compat.create_mesh(MPI.COMM_SELF, cells, points)
        self.constants = {k: fem.Constant(self.domain, float(v)) for k, v in (constants or {}).items()}
        self.eps = fem.Constant(self.domain, np.zeros((3, 3)))
        self.state = fem.Constant(self.domain, np.zeros(state_size)) if state_size else None
        eps_var = ufl.variable(self.eps)
        sigma = stress(eps_var, self.state, **self.constants)
        point = np.zeros((1, 3))
        self._sigma = fem.Expression(sigma, point)
        self._tangent = fem.Expression(ufl.diff(sigma, eps_var), point)
        self._update = None
        if state_update is not None:
            self._update = fem.Expression(state_update(self.eps, self.state, **self.constants), point)
        self._numpy_update = numpy_update
        self._committed = np.zeros(state_size)
        self._cells = np.array([0], dtype=np.int32)

    def _numpy_state(self, eps: np.ndarray) -> np.ndarray:
        values = {k: float(c.value) for k, c in self.constants.items()}
        return np.asarray(self._numpy_update(eps, self._committed.copy(), **values), dtype=float)

    def _eval(self, expr: fem.Expression, eps: np.ndarray) -> np.ndarray:
        self.eps.value[:] = eps
        if self._numpy_update is not None:
            self.state.value[:] = self._numpy_state(eps)
        return expr.eval(self.domain, self._cells)[0]

    def stress(self, eps: np.ndarray) -> np.ndarray:
        return self._eval(self._sigma, eps).reshape(3, 3)

    def tangent(self, eps: np.ndarray) -> np.ndarray:
        return self._eval(self._tangent, eps).reshape(3, 3, 3, 3)

    def commit(self, eps: np.ndarray) -> None:
        if self._update is not None:
            self.state.value[:] = self._eval(self._update, eps)
        elif self._numpy_update is not None:
            self._committed = self._numpy_state(eps)
            self.state.value[:] = self._committed


def vmib_point(params: vmib.VMIBParameters, rule_name: str, irreversible: bool = True,
               linear: bool = False, fracture_energy: float | None = None,
               element_size: float | None = None, band_onset: float = vmib.BAND_ONSET) -> PointLaw:
    """The VMIB law at a point; the state is the bond history per direction, as in the scenes (κ_max,
    or with a crack band the damage). With a fracture energy [J/m²] and an element size [m], the crack
    band's stretch of a cell that size in every direction, from `band_onset` on each bond's branch
    (refused where the stretch would not be positive)."""
    params.check()
    rule = get_rule(rule_name)
    constants = {k: getattr(params, k) for k in ("E", "nu", "eps_t", "eps_c", "c", "n", "f_min")}
    stretch = None
    if fracture_energy is not None:
        check_finite_range("element-size", element_size, low=0.0, low_open=True, hint=" m")
        check_finite_range("fracture-energy", fracture_energy, low=0.0, low_open=True, hint=" J/m²")
        check_finite_range("band-onset", band_onset, low=1.0, high=vmib.MAX_BAND_ONSET)
        beta = float(vmib.crack_band_stretch(fracture_energy, element_size, params.E, params.nu, params.eps_t,
                                             params.c, params.n, band_onset))
        if not beta > 0.0:
            largest = fracture_energy / vmib.separation_energy(params.E, params.nu, params.eps_t, params.c,
                                                               params.n, part="pre", onset=band_onset)
            raise ParameterError(f"element-size = {element_size:g} m: must be under {largest:.4g} m for "
                                 f"fracture-energy = {fracture_energy:g} J/m² (a larger cell dissipates "
                                 "more before the stretch's onset on its bonds)")
        stretch = beta

    def stress(eps, state, **p):
        return vmib.stress(eps, rule, **p, history=state, linear=linear, stretch=stretch, onset=band_onset,
                           transition=params.eps_b_transition)

    def update(eps, state, **p):
        current = vmib.history_measures(eps, rule, p["eps_t"], p["eps_c"], p["c"], p["n"], stretch,
                                        band_onset, params.eps_b_transition)
        return ufl.as_vector([ufl.max_value(current[i], state[i]) for i in range(rule.num_directions)])

    if not irreversible or linear:
        return PointLaw(stress, constants)
    return PointLaw(stress, constants, rule.num_directions, update)


def damage_point(params: damage.DamageParameters) -> PointLaw:
    """The damage law at a point (numbers only); the state is D, updated by the scenes' damage_update."""
    params.check()
    constants = {k: getattr(params, k) for k in damage.FIELD_NAMES} | {"D_max": params.D_max}

    def stress(eps, state, **p):
        return damage.stress(eps, state[0], p["E"], p["nu"])

    def update(eps, state, **p):
        eigs = np.linalg.eigvalsh(eps)[None]
        return damage.damage_update(eigs, state, **p, tension_onset=params.tension_onset)

    return PointLaw(stress, constants, 1, numpy_update=update)


MODELS: dict[str, Callable[[argparse.Namespace], PointLaw]] = {
    "vmib": lambda a: vmib_point(
        vmib.VMIBParameters(E=a.E, nu=a.nu, eps_t=a.eps_t, eps_c=a.eps_c, c=a.c, n=a.n, f_min=a.f_min,
                            eps_b_transition=a.eps_b_transition, allow_high_poisson=a.allow_high_poisson),
        a.rule, not a.reversible,
        fracture_energy=a.fracture_energy, element_size=a.element_size, band_onset=a.band_onset),
    "damage": lambda a: damage_point(damage.DamageParameters(
        E=a.E, nu=a.nu, sigma_t=a.sigma_t, sigma_c=a.sigma_c, phi=a.phi, lam=a.lam, D_max=a.d_max,
        tension_onset=a.tension_onset)),
}


def _strain_at(path: str, s: float, free: np.ndarray) -> np.ndarray:
    eps = np.zeros((3, 3))
    if path == "triaxial-tension":
        return s * np.eye(3)
    if path == "shear":
        eps[0, 1] = eps[1, 0] = s / 2
        return eps
    eps[0, 0] = s
    if path == "uniaxial-stress":
        for (i, j), value in zip(_VOIGT[1:], free, strict=True):
            eps[i, j] = eps[j, i] = value
    return eps


def _lateral_stress_free(law: PointLaw, s: float, free: np.ndarray) -> np.ndarray:
    """Solve the five strains other than ε_xx so that every stress component but σ_xx vanishes."""
    scale = max(abs(law.tangent(np.zeros((3, 3)))[0, 0, 0, 0]), 1.0)
    for _ in range(50):
        eps = _strain_at("uniaxial-stress", s, free)
        sig = law.stress(eps)
        residual = np.array([sig[i, j] for i, j in _VOIGT[1:]])
        if np.abs(residual).max() <= 1e-12 * scale * max(abs(s), 1e-300):
            return free
        C = law.tangent(eps)
        # ∂σ_ij/∂(free strain kl): symmetric tensor strains count both (k,l) and (l,k)
        J = np.array([[C[i, j, k, m] + (C[i, j, m, k] if k != m else 0.0) for k, m in _VOIGT[1:]]
                      for i, j in _VOIGT[1:]])
        free = free - np.linalg.solve(J, residual)
    raise PathStopped(f"uniaxial-stress: no state with zero lateral stress near strain {s:g} "
                      "(the material point snaps back: its lateral strains jump)")


class PathStopped(Exception):
    """The strain path cannot be continued (no equilibrium of the mixed control near the last state)."""


def drive(law: PointLaw, path: str, max_strain: float, steps: int) -> dict:
    """Drive `law` along `path`; histories of the controlled strain and conjugate stress, and the peak."""
    check_choice("path", path, PATHS)
    i, j = _CONTROLLED[path]
    strains, stresses, eps_hist, sig_hist = [], [], [], []
    free = np.zeros(5)
    stopped = ""
    for s in np.linspace(0.0, max_strain, steps + 1):
        if path == "uniaxial-stress":
            try:
                free = _lateral_stress_free(law, s, free)
            except PathStopped as err:
                stopped = str(err)
                break
        eps = _strain_at(path, s, free)
        sig = law.stress(eps)
        law.commit(eps)
        strains.append(float(s))
        stresses.append(float(sig[i, j]))
        eps_hist.append(eps.tolist())
        sig_hist.append(sig.tolist())
    return {"path": path, "strain": strains, "stress": stresses, "strain_tensor": eps_hist,
            "stress_tensor": sig_hist, "peak": peak(np.array(strains), np.array(stresses)),
            "dissipated_energy": dissipated_energy(np.array(eps_hist), np.array(sig_hist)).tolist(),
            "stopped": stopped}


def dissipated_energy(strain: np.ndarray, stress: np.ndarray) -> np.ndarray:
    """(k,) work ∫σ:dε (trapezoidal) minus ½ σ:ε at each of k (3, 3) tensor states: the energy a
    secant-unloading point has dissipated [J/m³]."""
    if len(strain) == 0:
        return np.zeros(0)
    increments = np.einsum("kij,kij->k", 0.5 * (stress[1:] + stress[:-1]), np.diff(strain, axis=0))
    work = np.concatenate([[0.0], np.cumsum(increments)])
    return work - 0.5 * np.einsum("kij,kij->k", stress, strain)


def peak(strain: np.ndarray, stress: np.ndarray) -> dict:
    """Largest |stress| along the path, refined by the parabola through the three samples around it
    when the maximum is smooth: the second difference next to it agrees with the central one within
    50 %. At a brittle drop (a kink) the sample itself is reported: a parabola would overshoot."""
    k = int(np.argmax(np.abs(stress)))
    s, y = float(strain[k]), float(stress[k])
    uniform = len(strain) > 2 and np.allclose(np.diff(strain), strain[1] - strain[0])
    if 0 < k < len(stress) - 1 and uniform and len(stress) >= 4:
        y0, y1, y2 = stress[k - 1:k + 2]
        central = y0 - 2 * y1 + y2
        side = stress[k - 2] - 2 * y0 + y1 if k >= 2 else y1 - 2 * y2 + stress[k + 2]
        if central != 0.0 and abs(side - central) <= 0.5 * abs(central):
            h = strain[1] - strain[0]
            t = 0.5 * (y0 - y2) / central
            s, y = float(strain[k] + t * h), float(y1 - 0.25 * (y0 - y2) * t)
    return {"strain": s, "stress": y}


def parser() -> argparse.ArgumentParser:
    p = Parser(prog="python3 -m rockfrac_fx.point", description=__doc__.split("\n\n")[0],
               formatter_class=argparse.HelpFormatter)
    p.add_argument("--model", default="vmib", help=f"constitutive model: {', '.join(MODELS)}")
    p.add_argument("--path", default="uniaxial-strain", help=f"strain path: {', '.join(PATHS)}")
    p.add_argument("--max-strain", type=float, default=4e-4,
                   help="final controlled strain (negative: compression)")
    p.add_argument("--steps", type=int, default=200, help="number of equal strain increments")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    p.add_argument("--list-rules", action="store_true", help="print the sphere rules as JSON and exit")
    p.add_argument("--E", type=float, default=None,
                   help="Young's modulus [Pa] (default: the model's, 30.5e9 vmib, 73.5e9 damage)")
    p.add_argument("--nu", type=float, default=None,
                   help="Poisson's ratio (default: the model's, 0.2 vmib, 0.25 damage)")
    v = p.add_argument_group("vmib")
    d = vmib.VMIBParameters()
    v.add_argument("--rule", default="bazant-oh-21", help="sphere rule (see --list-rules)")
    v.add_argument("--eps-t", type=float, default=d.eps_t, help="bond strain scale in tension")
    v.add_argument("--eps-c", type=float, default=d.eps_c, help="bond strain scale in compression")
    v.add_argument("--c", type=float, default=d.c, help="shape coefficient c of f")
    v.add_argument("--n", type=float, default=d.n, help="shape exponent n of f (>= 1)")
    v.add_argument("--f-min", type=float, default=d.f_min, help="residual bond integrity in [0, 0.1]")
    v.add_argument("--eps-b-transition", type=float, default=d.eps_b_transition,
                   help="width [eps_t] of the compressive eps_n over which a bond's strain scale passes "
                        f"from eps_t to eps_c, in [0, {vmib.MAX_TRANSITION:g}] (0: the paper's switch)")
    v.add_argument("--allow-high-poisson", action="store_true", help="accept nu >= 0.25 (r <= 0)")
    v.add_argument("--reversible", action="store_true", help="no bond history (bonds heal on unloading)")
    v.add_argument("--fracture-energy", type=float, default=None,
                   help="crack band: G_f [J/m²] a cell of --element-size dissipates per unit crack area "
                        "(off: the paper's law)")
    v.add_argument("--element-size", type=float, default=None,
                   help="crack band: the cell size h [m] the point stands for (with --fracture-energy)")
    v.add_argument("--band-onset", type=float, default=vmib.BAND_ONSET,
                   help="crack band: the bond log-slope at which the stretch starts, in "
                        f"[1, {vmib.MAX_BAND_ONSET:g}]")
    g = p.add_argument_group("damage")
    dd = damage.DamageParameters()
    g.add_argument("--sigma-t", type=float, default=dd.sigma_t, help="tensile strength [Pa]")
    g.add_argument("--sigma-c", type=float, default=dd.sigma_c,
                   help="uniaxial compressive strength [Pa]")
    g.add_argument("--phi", type=float, default=dd.phi, help="friction angle [degrees]")
    g.add_argument("--lambda", dest="lam", type=float, default=dd.lam,
                   help="residual strength ratio in (0, 1]")
    g.add_argument("--d-max", type=float, default=dd.D_max, help="cap on the damage D, in [0, 1)")
    g.add_argument("--tension-onset", default=dd.tension_onset,
                   help=f"tensile failure criterion: {', '.join(damage.TENSION_ONSETS)}")
    return p


def check_arguments(args: argparse.Namespace) -> None:
    """Every option, before anything is built: the model's parameters with their full ranges, and the
    other model's own options too (a bad value there is a mistake even if this run ignores it)."""
    check_choice("model", args.model, MODELS)
    defaults = vmib.VMIBParameters() if args.model == "vmib" else damage.DamageParameters()
    args.E = defaults.E if args.E is None else args.E   # the paper's tables: 1 (VMIB), 2 (damage)
    args.nu = defaults.nu if args.nu is None else args.nu
    check_choice("path", args.path, PATHS)
    check_int_range("steps", args.steps, low=2, high=10**6)
    check_finite_range("max-strain", args.max_strain, low=-0.5, high=0.5)
    if args.max_strain == 0.0:
        raise ParameterError("max-strain = 0.0: must be non-zero, in [-0.5, 0.5]")
    check_rule(args.rule)
    if (args.fracture_energy is None) != (args.element_size is None):
        raise ParameterError("fracture-energy, element-size: give both (the crack band) or neither")
    # E and ν are checked in the range of the model that runs; the other model's check uses its defaults
    mine = {"E": args.E, "nu": args.nu}
    vmib.VMIBParameters(**(mine if args.model == "vmib" else {}), eps_t=args.eps_t, eps_c=args.eps_c,
                        c=args.c, n=args.n, f_min=args.f_min, eps_b_transition=args.eps_b_transition,
                        allow_high_poisson=args.allow_high_poisson).check()
    damage.DamageParameters(**(mine if args.model == "damage" else {}), sigma_t=args.sigma_t,
                            sigma_c=args.sigma_c, phi=args.phi, lam=args.lam, D_max=args.d_max,
                            tension_onset=args.tension_onset).check()


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    rank0 = MPI.COMM_WORLD.rank == 0
    if args.list_rules:
        if rank0:
            print(json.dumps(rule_table(), indent=1))
        return 0
    check_arguments(args)
    law = MODELS[args.model](args)
    result = {"model": args.model, "parameters": {k: v for k, v in vars(args).items()
                                                  if k not in ("json", "list_rules")}}
    result |= drive(law, args.path, args.max_strain, args.steps)
    if rank0:
        if args.json:
            print(json.dumps(result))
        else:
            print(f"# {args.model} {args.path}: strain, stress [Pa]")
            for s, y in zip(result["strain"], result["stress"], strict=True):
                print(f"{s:.6e} {y:.6e}")
            print(f"# dissipated energy: {result['dissipated_energy'][-1]:.6e} J/m³")
            print(f"# peak: strain {result['peak']['strain']:.6e}, stress {result['peak']['stress']:.6e}")
    return 0


if __name__ == "__main__":
    run_cli(lambda: main(sys.argv[1:]))
