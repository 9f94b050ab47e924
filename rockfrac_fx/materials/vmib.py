"""Virtual multidimensional internal bonds (VMIB): stress as a sphere integral over bond directions.

Paper eqs. (1)-(3), in the form of docs/design.md §3. For a bond direction ξ and small strain ε:

    ε_n = ξ·ε·ξ                       normal bond strain
    γ   = ε·ξ − ε_n ξ                 shear strain vector (|γ|² = ξ·εᵀε·ξ − ε_n²)
    q   = (|ε_n|/ε_b)^n + (|γ|²/ε_b²)^n              bond exponent, κ = q^(1/n) the normalised stretch
    f   = exp(−c q) = exp(−c κ^n)     bond evolution function (paper eq. 2 as written)
    f_r = f_min + (1 − f_min) f       with a small residual integrity f_min (ours, default 1e-6) so a
                                      fully broken band keeps the stiffness matrix non-singular
    σ   = Σ_i w_i f_i [k ε_n ξ⊗ξ + r sym(ξ⊗γ)]        fixed sphere rule, one ξ per ± pair
    k   = 3E/(4π(1−2ν)),   r = 3E(1−4ν)/(4π(1+ν)(1−2ν))

ε_b = ε_t when ε_n ≥ 0 and ε_c otherwise. Bonds do not heal: with a history κ_max (one value per
direction) f uses max(κ, κ_max). A single bond peaks at κ = (c n)^(−1/n).

The forms use q, never κ = q^(1/n): the root has an infinite derivative at zero strain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI
from scipy import special

from rockfrac_fx import compat
from rockfrac_fx.materials.base import Material
from rockfrac_fx.materials.cell_stress import CellStress
from rockfrac_fx.sphere import SphereRule
from rockfrac_fx.state import State
from rockfrac_fx.stepping import within_limit
from rockfrac_fx.validate import ParameterError, check_choice, check_finite_range

ASSEMBLIES = ("expression", "form")
"""How a scene assembles the VMIB bulk terms: "expression" evaluates σ and its tangents once per cell
(`rockfrac_fx.materials.cell_stress`), "form" expands the sphere sum inside every element tensor (the
reference)."""
DEFAULT_ASSEMBLY = "expression"     # the faster one (docs/vmib_assembly.md)


@dataclass(frozen=True)
class VMIBParameters:
    """Macro constants and bond-law shape. Defaults: the paper's Table 1 (ε_c is our choice: 10 ε_t)."""

    E: float = 30.5e9            # Young's modulus [Pa]
    nu: float = 0.20             # Poisson's ratio [-]
    eps_t: float = 0.105e-3      # bond strain scale in tension [-]
    eps_c: float = 1.05e-3       # bond strain scale in compression [-] (not given in the paper)
    c: float = 0.15              # shape coefficient of f
    n: float = 4.0               # shape exponent of f
    f_min: float = 1e-6          # residual bond integrity (0: none; exp underflows to 0 when fully broken)
    allow_high_poisson: bool = False   # ν ≥ 0.25 makes r ≤ 0: the damaged secant can become indefinite

    def check(self) -> None:
        """Raise ValueError naming the first parameter outside its allowed range."""
        check_finite_range("E", self.E, low=0.0, low_open=True)
        nu_max = 0.5 if self.allow_high_poisson else 0.25
        check_finite_range("nu", self.nu, low=0.0, high=nu_max, high_open=True,
                           hint="" if self.allow_high_poisson else
                           " (VMIB: r = 0 at 0.25 and the damaged tangent turns indefinite above; "
                           "pass allow_high_poisson / --allow-high-poisson to accept that)")
        for name in ("eps_t", "eps_c", "c"):
            check_finite_range(name, getattr(self, name), low=0.0, low_open=True)
        check_finite_range("f_min", self.f_min, low=0.0, high=0.1)
        check_finite_range("n", self.n, low=1.0, high=50.0,
                           hint=" (n < 1 makes the tangent infinite at zero strain)")


def bond_stiffness(E, nu) -> tuple:
    """Normal and shear bond stiffness (k, r) from E and ν (paper eq. 3); numbers or UFL."""
    k = 3 * E / (4 * math.pi * (1 - 2 * nu))
    r = 3 * E * (1 - 4 * nu) / (4 * math.pi * (1 + nu) * (1 - 2 * nu))
    return k, r


def peak_stretch(c: float, n: float) -> float:
    """Normalised stretch κ at which a single bond's force k ε f(ε) peaks: (c n)^(−1/n)."""
    return (c * n) ** (-1.0 / n)


def bond_kinematics(eps, xi: np.ndarray):
    """(ε_n, γ) of direction ξ for the UFL strain ε."""
    x = ufl.as_vector([float(v) for v in xi])
    eps_x = ufl.dot(eps, x)
    eps_n = ufl.dot(x, eps_x)
    return eps_n, eps_x - eps_n * x


def power(x, n):
    """xⁿ (UFL); a Python int n as products (binary powering), so the compiled law calls no pow(), the
    dearest operation of a bond; any other n (a float, a Constant) as x**n."""
    if not isinstance(n, int):
        return x**n
    result, base = None, x
    while n:
        if n & 1:
            result = base if result is None else result * base
        n >>= 1
        if n:
            base = base * base
    return result


def bond_exponent(eps_n, gamma, eps_t, eps_c, n, peak=None):
    """q = κ^n of one bond (UFL): the exponent of f = exp(−c q).

    peak: q_pk = 1/(c n) with a crack band (None: the paper's q). Past the peak q is then replaced by
    the bond's equivalent exponent q_e = q_pk ηⁿ, η the strain's magnitude over the one at which the
    ray through it reaches q_pk: with A = (|ε_n|/ε_b)ⁿ and B = (|γ|²/ε_b²)ⁿ, q(tε) = A tⁿ + B t²ⁿ, and
    solving for the peak gives q_e = ½ (A + √(A² + 4 q_pk B)). q_e = q for a bond without shear and
    where q ≤ q_pk; it is of degree n in the strain on every ray, so the crack band's stretch of κ_e =
    q_e^(1/n) scales every bond's post-peak energy (docs/design.md §3). The root's argument is at least
    q_pk² where the branch is taken, so bounding it there keeps the derivative finite at zero strain."""
    eps_b = ufl.conditional(ufl.ge(eps_n, 0.0), eps_t, eps_c)
    normal = power(abs(eps_n) / eps_b, n)
    shear = power(ufl.dot(gamma, gamma) / eps_b**2, n)   # |γ|² as a dot product: never negative
    q = normal + shear
    if peak is None:
        return q
    root = ufl.sqrt(ufl.max_value(normal**2 + 4 * peak * shear, peak**2))
    return ufl.conditional(ufl.gt(q, peak), 0.5 * (normal + root), q)


def peak_exponent(c, n):
    """q_pk = 1/(c n): a bond's exponent at its peak (κ_pk = q_pk^(1/n), `peak_stretch`); numbers or
    UFL constants."""
    return 1.0 / (c * n)


def separation_integrals(c: float, n: float) -> tuple[float, float]:
    """(w_pre, w_post) = ∫ x e^(−c xⁿ) dx over [0, κ_pk] and [κ_pk, ∞): a bond's energy to full
    separation before and after its peak, in units of k ε_b² (closed form: with t = c xⁿ,
    ∫₀^X x e^(−c xⁿ) dx = c^(−2/n) γ(2/n, c Xⁿ)/n, and c κ_pkⁿ = 1/n)."""
    total = math.gamma(2 / n) / (n * c ** (2 / n))
    pre = total * float(special.gammainc(2 / n, 1 / n))
    return pre, total - pre


def bond_integrity(q, c, n, stretch=None):
    """f = exp(−c q), q = κⁿ (UFL); with a crack-band `stretch` β (≥ 1) the branch past the bond peak
    κ_pk is stretched along the strain, the bond force k ε_b κ f unchanged up to κ_pk:

        f̃(κ) = (κ̃/κ) exp(−c κ̃ⁿ),   κ̃ = κ_pk + (κ − κ_pk)/β   for κ > κ_pk,

    so the bond's energy to separation is k ε_b² (w_pre + β w_post) (`separation_integrals`). κ is taken
    from max(q, q_pk)^(1/n) there, whose derivative stays finite where q = 0."""
    f = ufl.exp(-c * q)
    if stretch is None:
        return f
    q_pk = 1.0 / (c * n)
    kappa_pk = q_pk ** (1.0 / n)
    kappa = ufl.max_value(q, q_pk) ** (1.0 / n)
    stretched = kappa_pk + (kappa - kappa_pk) / stretch
    return ufl.conditional(ufl.gt(q, q_pk), stretched / kappa * ufl.exp(-c * power(stretched, n)), f)


def bond_integrity_values(kappa: np.ndarray, c: float, n: float,
                          stretch: np.ndarray | None = None) -> np.ndarray:
    """`bond_integrity` in numpy, of the stretch κ (not q)."""
    if stretch is None:
        return np.exp(-c * kappa**n)
    kappa_pk = peak_stretch(c, n)
    past = kappa > kappa_pk
    stretched = np.where(past, kappa_pk + (kappa - kappa_pk) / stretch, kappa)
    return np.where(past, stretched / np.maximum(kappa, kappa_pk) * np.exp(-c * stretched**n),
                    np.exp(-c * kappa**n))


def stretches(eps, rule: SphereRule, eps_t, eps_c, n, peak=None) -> ufl.core.expr.Expr:
    """UFL vector of κ = q^(1/n) for every direction of the rule (what the history stores); with a
    crack band (`peak` = q_pk) the equivalent stretch κ_e (`bond_exponent`)."""
    values = []
    for xi in rule.directions:
        eps_n, gamma = bond_kinematics(eps, xi)
        values.append(bond_exponent(eps_n, gamma, eps_t, eps_c, n, peak) ** (1.0 / n))
    return ufl.as_vector(values)


def stress(eps, rule: SphereRule, E, nu, eps_t, eps_c, c, n, f_min=0.0, history=None, linear: bool = False,
           acting=None, loading_ties: bool = False, stretch=None):
    """VMIB stress for the UFL strain `eps`.

    history: UFL vector of κ_max per direction (None: reversible, f from the current strain).
    linear:  f = 1 (the linear limit, which must reproduce isotropic elasticity exactly).
    acting:  strain the bond forces act on, with f still evaluated at `eps` (default `eps`):
             stress(ε(u), acting=ε(δu)) is the secant operator, linear in δu and positive definite
             for ν < 0.25 — the robust fallback when the consistent tangent is too indefinite.
    loading_ties: where a bond's stretch ties its history (q = q_max, every loading bond of a committed
             state) differentiate along continued loading instead of unloading. The values are the
             same; the tangent at a committed state becomes the one of continued loading (what
             dissipation control linearises) instead of the secant (what keeps Newton from a
             homogeneous softening state on the homogeneous branch under load control).
    stretch: UFL vector of the crack-band stretch β per direction (`bond_integrity`), or None: the
             paper's law.
    """
    k, r = bond_stiffness(E, nu)
    sigma = 0
    for i, (xi, w) in enumerate(zip(rule.directions, rule.weights, strict=True)):
        x = ufl.as_vector([float(v) for v in xi])
        eps_n, gamma = bond_kinematics(eps, xi)
        act_n, act_gamma = (eps_n, gamma) if acting is None else bond_kinematics(acting, xi)
        bond = k * act_n * ufl.outer(x, x) + r * ufl.sym(ufl.outer(x, act_gamma))
        if linear:
            sigma = sigma + float(w) * bond
            continue
        q = bond_exponent(eps_n, gamma, eps_t, eps_c, n, None if stretch is None else peak_exponent(c, n))
        if history is not None:
            q_max = power(history[i], n)
            q = ufl.conditional(ufl.ge(q, q_max), q, q_max) if loading_ties else ufl.max_value(q, q_max)
        f = bond_integrity(q, c, n, None if stretch is None else stretch[i])
        sigma = sigma + float(w) * (f_min + (1 - f_min) * f) * bond
    return sigma


def dissipation(eps, rule: SphereRule, E, nu, eps_t, eps_c, c, n, f_min=0.0, history=None, stretch=None):
    """Energy density [J/m³] the bonds dissipate from their history κ_max to the trial state at `eps`:

        Σ_i w_i ψ_i(ε) (f_r(κ_max,i) − f_r(max(κ_i, κ_max,i))),   ψ = ½ (k ε_n² + r |γ|²),

    the energy a bond's integrity drop releases, with ψ at the end of the step (for a monotonic step
    an upper bound of ∫ ψ (−df)). Zero where no bond passes its history."""
    k, r = bond_stiffness(E, nu)
    total = 0
    for i, (xi, w) in enumerate(zip(rule.directions, rule.weights, strict=True)):
        eps_n, gamma = bond_kinematics(eps, xi)
        q_old = power(history[i], n)
        peak = None if stretch is None else peak_exponent(c, n)
        q = ufl.max_value(bond_exponent(eps_n, gamma, eps_t, eps_c, n, peak), q_old)
        psi = 0.5 * (k * eps_n**2 + r * ufl.dot(gamma, gamma))
        beta = None if stretch is None else stretch[i]
        drop = bond_integrity(q_old, c, n, beta) - bond_integrity(q, c, n, beta)
        total = total + float(w) * psi * (1 - f_min) * drop
    return total


def integrity(kappa_max: np.ndarray, rule: SphereRule, c: float, n: float,
              stretch: np.ndarray | None = None) -> np.ndarray:
    """Weighted fraction of intact bonds Σ w f(κ_max) / 4π per cell (1 intact, 0 fully broken)."""
    return bond_integrity_values(kappa_max, c, n, stretch) @ rule.weights / (4 * math.pi)


def crack_band_stretch(fracture_energy: float, extent: np.ndarray, E: float, nu: float, eps_t: np.ndarray,
                       c: float, n: float) -> np.ndarray:
    """The stretch β of each bond whose cell is `extent` [m] across along the bond's direction:
    under equal triaxial tension every bond stretches alike and a unit volume dissipates
    Σ_i w_i k ε_t² (w_pre + β w_post) = 4π k ε_t² (w_pre + β w_post) to full separation; β makes that
    G_f / h (the crack band of Bažant & Oh: a band one cell wide dissipates G_f per unit crack area),
    h the cell's extent along the bond, the width of a band the bond's crack would open across."""
    k, _ = bond_stiffness(E, nu)
    pre, post = separation_integrals(c, n)
    return (fracture_energy / (4 * math.pi * k * eps_t**2 * extent) - pre) / post


def separation_energy(E: float, nu: float, eps_t: float, c: float, n: float, part: str = "all") -> float:
    """The energy per unit volume [J/m³] the paper's law (no stretch) dissipates under equal triaxial
    tension: 4π k ε_t² (w_pre + w_post) to full separation ("all"), or only the part before the bond
    peak ("pre", what no stretch can change: G_f / h must exceed it)."""
    k, _ = bond_stiffness(E, nu)
    pre, post = separation_integrals(c, n)
    return 4 * math.pi * k * eps_t**2 * (pre if part == "pre" else pre + post)


class VMIB:
    """The VMIB law bound to a scene: constants, the bond history and the step hooks.

    irreversible=False drops the history (f from the current strain): no DG0 field of one value per
    direction, no history update after each step — right for monotonic scenes and material tests.
    max_new_broken: how many cells may have a bond newly pass the peak in one step before the stepper
    is asked to cut back (None: no bound).
    weak_zone, weak_factor: cells whose centroid satisfies weak_zone(x) (x of shape (3, N)) have their
    bond strain scales ε_t, ε_c multiplied by weak_factor — a deterministic flaw that fixes where the
    crack localises (None: uniform).
    cut_integrity: with an element partition, a cell is cut once its worst bond's integrity f falls to
    this value: 0.01 (default) a fully softened bond; exp(−1/n) ≈ 0.78 the bond's peak, so the crack
    takes over before the cell softens (more robust where softening cells make Newton stall).
    fracture_energy: G_f [J/m²] of the crack band (None: the paper's law, unchanged): each bond's branch
    past its peak is stretched (`bond_integrity`) so that a cell dissipates G_f / h to full separation
    under equal triaxial tension, h the cell's extent along the bond (`crack_band_stretch`); β < 1
    steepens it. A mesh with a cell too coarse for G_f (G_f / h at or below the energy the bond
    dissipates before its peak, which no stretch changes) is refused when the law is built.
    assembly: one of ASSEMBLIES (docs/vmib_assembly.md measures both).
    """

    name = "vmib"

    def __init__(self, params: VMIBParameters, rule: SphereRule, irreversible: bool = True,
                 max_new_broken: int | None = None, weak_zone=None, weak_factor: float = 0.9,
                 cut_integrity: float = 0.01, fracture_energy: float | None = None,
                 assembly: str = DEFAULT_ASSEMBLY):
        params.check()
        self.assembly = check_choice("vmib-assembly", assembly, ASSEMBLIES)
        if fracture_energy is not None:
            check_finite_range("fracture-energy", fracture_energy, low=0.0, low_open=True, hint=" J/m²")
        self.fracture_energy = fracture_energy
        check_finite_range("cut_integrity", cut_integrity, low=0.0, high=1.0, low_open=True, high_open=True)
        self.cut_integrity = cut_integrity
        check_finite_range("weak_factor", weak_factor, low=0.0, high=1.0, low_open=True)
        self.weak_zone = weak_zone
        self.weak_factor = weak_factor
        self.params = params
        self.rule = rule
        self.irreversible = irreversible
        self.max_new_broken = max_new_broken

    def constants(self, domain) -> dict:
        """The constants the law's UFL reads: fem.Constants, but an integral n as a Python int (`power`:
        products instead of pow(); n is fixed for the scene's life, and the Python side reads
        `params`)."""
        p = self.params
        names = ("E", "nu", "eps_t", "eps_c", "c", "f_min")
        n = int(p.n) if float(p.n).is_integer() else fem.Constant(domain, float(p.n))
        return {name: fem.Constant(domain, float(getattr(p, name))) for name in names} | {"n": n}

    def summary(self) -> dict:
        """The law's parameters as numbers (summary.json; restarts compare them)."""
        p = self.params
        names = ("E", "nu", "eps_t", "eps_c", "c", "n", "f_min")
        return {name: float(getattr(p, name)) for name in names} | {"rule": self.rule.name,
                                                                     "fracture_energy": self.fracture_energy}

    def build(self, domain, eps, cut_mask=None) -> Material:
        """The VMIB material of `domain` (rockfrac_fx.materials.base). cut_mask is not used: a cut
        cell's bonds keep their history, the element partition scales its bulk."""
        self.domain = domain
        self.const = k = self.constants(domain)
        if self.weak_zone is not None:
            scale = fem.Function(compat.dg0_space(domain), name="strength_scale")
            centroids = compat.cell_vertex_coordinates(domain).mean(axis=1)
            scale.x.array[:] = np.where(self.weak_zone(centroids.T), self.weak_factor, 1.0)
            k["eps_t"], k["eps_c"] = k["eps_t"] * scale, k["eps_c"] * scale
        history = stretch = self.stretch = None
        if self.fracture_energy is not None:
            self.stretch = self._crack_band(domain, scale.x.array if self.weak_zone is not None else 1.0)
            stretch = self.stretch
        if self.irreversible:
            space = compat.dg0_space(domain, (self.rule.num_directions,))
            self.kappa_max = fem.Function(space, name="bond_stretch_max")
            history = self.kappa_max

        def law(strain, **options):
            return stress(strain, self.rule, **k, history=history, stretch=stretch, **options)

        def secant(deps):
            return law(eps, acting=deps)

        def loading(strain):
            return law(strain, loading_ties=True)

        cell_stress = None
        if self.assembly == "expression":
            cell_stress = CellStress(domain, eps, law, loading if self.irreversible else None)
        if not self.irreversible:
            return Material(law(eps), secant=secant, parameters=self.summary(), cell_stress=cell_stress)
        self.history = BondHistory(self, domain, eps)
        self.history.update_integrity()
        return Material(law(eps), hooks=self.history, state=self.history, secant=secant,
                        loading_stress=loading(eps),
                        output=self.history.integrity, damage=lambda: 1.0 - self.history.integrity.x.array,
                        cut_candidates=self.history.cut_candidates,
                        dissipation=dissipation(eps, self.rule, **k, history=history, stretch=stretch),
                        parameters=self.summary(), cell_stress=cell_stress)

    def _crack_band(self, domain, strength_scale) -> fem.Function:
        """The DG0 field of the crack-band stretch β per cell and direction (collective); refuses a mesh
        with a cell too coarse for the fracture energy (β ≤ 0 somewhere)."""
        p = self.params
        vertices = compat.cell_vertex_coordinates(domain)
        along = vertices @ self.rule.directions.T                       # (cells, 4, m)
        extent = along.max(axis=1) - along.min(axis=1)
        eps_t = p.eps_t * np.asarray(strength_scale, dtype=float).reshape(-1, 1)
        beta = crack_band_stretch(self.fracture_energy, extent, p.E, p.nu, eps_t, p.c, p.n)
        n = compat.owned_cells(domain)
        lowest = domain.comm.allreduce(float(beta[:n].min()) if n else math.inf, op=MPI.MIN)
        if not lowest > 0.0:
            coarsest = domain.comm.allreduce(float(extent[:n].max()) if n else 0.0, op=MPI.MAX)
            strongest = p.eps_t * float(np.max(strength_scale))     # the most pre-peak energy
            largest = self.fracture_energy / separation_energy(p.E, p.nu, strongest, p.c, p.n, part="pre")
            raise ParameterError(f"fracture-energy = {self.fracture_energy:g} J/m²: only cells under "
                                 f"{largest:.4g} m across can dissipate it (a larger one dissipates more "
                                 f"before its bonds peak); the coarsest cell is {coarsest:.4g} m across: "
                                 "refine the mesh or raise the fracture energy")
        space = compat.dg0_space(domain, (self.rule.num_directions,))
        field = fem.Function(space, name="crack_band_stretch")
        field.x.array[:] = beta.reshape(-1)
        return field


class BondHistory:
    """Step hooks of the VMIB law: bound the bonds newly past the peak, then keep κ_max per direction.
    Stateful: κ_max (one row of directions per cell)."""

    key = "law"

    def __init__(self, law: VMIB, domain, eps):
        self.law = law
        self.comm = domain.comm
        space = law.kappa_max.function_space
        self.m = law.rule.num_directions
        self.n_owned = compat.owned_cells(domain)
        self.trial = fem.Function(space)
        self.integrity = fem.Function(compat.dg0_space(domain), name="bond_integrity")
        k = law.const
        peak = None if law.stretch is None else peak_exponent(k["c"], k["n"])
        self.expr = compat.expression(stretches(eps, law.rule, k["eps_t"], k["eps_c"], k["n"], peak), space)

    @property
    def peak(self) -> float:
        return peak_stretch(self.law.params.c, self.law.params.n)

    def _trial(self) -> np.ndarray:
        self.trial.interpolate(self.expr)
        return self.trial.x.array.reshape(-1, self.m)

    def newly_past_peak(self) -> int:
        """Owned cells (global count) whose worst bond passes the peak in the current trial state."""
        trial = self._trial()[: self.n_owned].max(axis=1)
        committed = self.law.kappa_max.x.array.reshape(-1, self.m)[: self.n_owned].max(axis=1)
        return int(self.comm.allreduce(int(np.count_nonzero((trial >= self.peak) & (committed < self.peak)))))

    def accept(self) -> tuple[bool, str]:
        return within_limit(self.newly_past_peak, self.law.max_new_broken, "newly past the bond peak",
                            "max_new_broken")

    def commit(self) -> None:
        kmax = self.law.kappa_max.x.array
        np.maximum(kmax, self._trial().reshape(-1), out=kmax)
        self.update_integrity()

    @property
    def _stretch(self) -> np.ndarray | None:
        return None if self.law.stretch is None else self.law.stretch.x.array.reshape(-1, self.m)

    def update_integrity(self) -> None:
        """Refresh the DG0 output field Σ w f(κ_max)/4π (1 intact, 0 broken)."""
        c, n = self.law.params.c, self.law.params.n
        kappa_max = self.law.kappa_max.x.array.reshape(-1, self.m)
        self.integrity.x.array[:] = integrity(kappa_max, self.law.rule, c, n, self._stretch)

    @property
    def broken(self) -> np.ndarray | float:
        """κ at which f ≤ 1e-12: a bond this stretched carries nothing (per bond with a crack band)."""
        c, n = self.law.params.c, self.law.params.n
        kappa = (np.log(1e12) / c) ** (1 / n)
        if self._stretch is None:
            return kappa
        return self.peak + self._stretch * (kappa - self.peak)

    def force(self) -> int:
        """Break the bonds past the peak in the worst cells of the current iterate (at most
        max_new_broken, default 1, cells chosen globally by their worst κ, ties by original cell index)."""
        trial = self._trial()[: self.n_owned]
        kmax = self.law.kappa_max.x.array.reshape(-1, self.m)
        broken = np.broadcast_to(self.broken, kmax.shape)
        worst = trial.max(axis=1)
        intact = (kmax[: self.n_owned] < broken[: self.n_owned]).all(axis=1)
        candidates = np.flatnonzero((worst >= self.peak) & intact)
        count = max(1, self.law.max_new_broken or 1)
        keys = compat.original_cell_index(self.law.domain)[candidates]
        offers = self.comm.allgather(list(zip(worst[candidates].tolist(), keys.tolist(), strict=True)))
        chosen = {key for _, key in _rank_with_ties([o for rank in offers for o in rank])[:count]}
        mine = candidates[np.isin(keys, list(chosen))]
        # the bonds of the chosen cells past the peak
        kmax[mine] = np.where(trial[mine] >= self.peak, broken[mine], kmax[mine])
        self.law.kappa_max.x.scatter_forward()
        self.update_integrity()
        return len(chosen)

    def cut_candidates(self) -> tuple[np.ndarray, None]:
        """Owned cells whose worst bond has softened to the law's cut_integrity (f ≤ f_cut), for the
        EPM to cut (normals: None, i.e. along the most tensile principal strain)."""
        c, n = self.law.params.c, self.law.params.n
        kmax = self.law.kappa_max.x.array.reshape(-1, self.m)[: self.n_owned]
        if self._stretch is not None:
            f = bond_integrity_values(kmax, c, n, self._stretch[: self.n_owned])
            return np.flatnonzero(f.min(axis=1) <= self.law.cut_integrity), None
        kappa_cut = (-np.log(self.law.cut_integrity) / c) ** (1 / n)
        return np.flatnonzero(kmax.max(axis=1) >= kappa_cut), None

    def post_step(self) -> int:
        return 0

    def state(self) -> State:
        return State(cells={"kappa_max": self.law.kappa_max.x.array.reshape(-1, self.m)})

    def restore_state(self, state: State) -> None:
        self.law.kappa_max.x.array[:] = state.cells["kappa_max"].reshape(-1)
        self.law.kappa_max.x.scatter_forward()
        self.update_integrity()


TIE = 1e-12   # worst stretches this close (relative) are equal: round-off differs between partitions


def _rank_with_ties(offers: list[tuple[float, int]]) -> list[tuple[float, int]]:
    """(worst κ, original cell index) pairs, most critical first; values within TIE (relative) of the
    first of their run count as tied and go by original cell index, so that the order is the same on
    any number of ranks (the κ of one cell differs between partitions by round-off)."""
    ranked, rest, start = [], sorted(offers, key=lambda o: -o[0]), 0
    while start < len(rest):
        top, end = rest[start][0], start + 1
        while end < len(rest) and rest[end][0] >= top - TIE * abs(top):
            end += 1
        ranked += sorted(rest[start:end], key=lambda o: o[1])
        start = end
    return ranked
