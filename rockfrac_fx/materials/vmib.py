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

ε_b = ε_t when ε_n ≥ 0 and ε_c otherwise (the paper's switch), or with a transition width w > 0 (ours,
default 0) ε_b = ε_t + (ε_c − ε_t) S(−ε_n/(w ε_t)), S the C¹ smoothstep clamped to [0, 1]: the switch
makes f jump where a sheared bond's ε_n changes sign, and Newton cannot converge to a state that sits
on the jump (docs/design.md §3). Bonds do not heal: with a history κ_max (one value per
direction) f uses max(κ, κ_max). A single bond peaks at κ = (c n)^(−1/n).

The forms use q, never κ = q^(1/n): the root has an infinite derivative at zero strain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem
from scipy import special

from rockfrac_fx import compat
from rockfrac_fx.materials.base import Material
from rockfrac_fx.materials.cell_stress import CellStress
from rockfrac_fx.materials.crack_band import BETA_MIN, CrackBand
from rockfrac_fx.sphere import SphereRule
from rockfrac_fx.state import State
from rockfrac_fx.stepping import within_limit
from rockfrac_fx.validate import check_choice, check_finite_range

ASSEMBLIES = ("expression", "form")
"""How a scene assembles the VMIB bulk terms: "expression" evaluates σ and its tangents once per cell
(`rockfrac_fx.materials.cell_stress`), "form" expands the sphere sum inside every element tensor (the
reference)."""
DEFAULT_ASSEMBLY = "expression"     # the faster one (docs/vmib_assembly.md)


MAX_TRANSITION = 1.0
"""The widest ε_b transition, in units of ε_t: wider, it is no longer a regularisation of the switch."""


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
    eps_b_transition: float = 0.0  # width w [ε_t] of the compressive ε_n over which ε_b passes from ε_t
    #                                to ε_c (0: the paper's switch at ε_n = 0; `strain_scale`)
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
        check_finite_range("eps_b_transition", self.eps_b_transition, low=0.0, high=MAX_TRANSITION,
                           hint=" (in units of eps_t)")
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


def strain_scale(eps_n, eps_t, eps_c, transition: float = 0.0):
    """ε_b of a bond of normal strain ε_n (UFL). transition = 0: the paper's switch, ε_t where ε_n ≥ 0 and
    ε_c otherwise. transition = w > 0: ε_t + (ε_c − ε_t) S(s), s = −ε_n/(w ε_t) clamped to [0, 1] and
    S(s) = s²(3 − 2s): the same ε_b wherever ε_n ≥ 0 or ε_n ≤ −w ε_t, continuous with a continuous
    derivative in between, so that f is continuous where a sheared bond's ε_n changes sign (with the
    switch, its shear part B = (|γ|²/ε_b²)ⁿ jumps there by (ε_c/ε_t)^(2n))."""
    if transition == 0.0:
        return ufl.conditional(ufl.ge(eps_n, 0.0), eps_t, eps_c)
    s = ufl.min_value(ufl.max_value(-eps_n / (transition * eps_t), 0.0), 1.0)
    return eps_t + (eps_c - eps_t) * s * s * (3 - 2 * s)


def bond_parts(eps_n, gamma, eps_t, eps_c, n, transition: float = 0.0):
    """(A, B) = ((|ε_n|/ε_b)ⁿ, (|γ|²/ε_b²)ⁿ) of one bond (UFL; ε_b from `strain_scale`): its exponent is
    q = A + B."""
    eps_b = strain_scale(eps_n, eps_t, eps_c, transition)
    normal = power(abs(eps_n) / eps_b, n)
    shear = power(ufl.dot(gamma, gamma) / eps_b**2, n)   # |γ|² as a dot product: never negative
    return normal, shear


def bond_exponent(eps_n, gamma, eps_t, eps_c, n, transition: float = 0.0):
    """q = κ^n of one bond (UFL): the exponent of f = exp(−c q)."""
    normal, shear = bond_parts(eps_n, gamma, eps_t, eps_c, n, transition)
    return normal + shear


BAND_ONSET = 4.0
"""The crack band's onset m on a bond's ray (`band_integrity`): the stretch starts where the bond's
log-slope −d ln f / d ln t = c n (A tⁿ + 2B t²ⁿ) reaches m, m = 1 being the ray peak. m = 4 (the ray
force down to 67 % of its peak on a normal bond) leaves every bond on the paper's branch until its
cell's stress has peaked on the uniaxial paths (docs/design.md §3): the band leaves the cell's peak
stress the paper's there."""
MAX_BAND_ONSET = 16.0      # past it (n = 4) the stretch acts on under 0.5 % of a normal bond's energy


def peak_exponent(c, n):
    """q_pk = 1/(c n): a bond's exponent at its peak (κ_pk = q_pk^(1/n), `peak_stretch`); numbers or
    UFL constants."""
    return 1.0 / (c * n)


def separation_integrals(c: float, n: float, onset: float = 1.0) -> tuple[float, float]:
    """(w_pre, w_post) = ∫ x e^(−c xⁿ) dx over [0, κ_m] and [κ_m, ∞): a normal bond's energy to full
    separation before and after the point κ_m of its branch where c n κ_mⁿ = `onset` (1: its peak κ_pk),
    in units of k ε_b² (closed form: with t = c xⁿ, ∫₀^X x e^(−c xⁿ) dx = c^(−2/n) γ(2/n, c Xⁿ)/n)."""
    total = math.gamma(2 / n) / (n * c ** (2 / n))
    pre = total * float(special.gammainc(2 / n, onset / n))
    return pre, total - pre


def band_integrity(normal, shear, c, n, stretch, onset=BAND_ONSET):
    """The crack band's integrity f̃ of one bond at the current strain (UFL; `bond_parts` A, B, the
    stretch β > 0 of the cell, the onset m ≥ 1), docs/design.md §3. On the ray ε → tε the exponent is
    A tⁿ + B t²ⁿ and the bond's force along it, ∝ t f, has the log-slope 1 − c n (A tⁿ + 2 B t²ⁿ): it
    peaks where A tⁿ + 2 B t²ⁿ = q_pk = 1/(c n), and the stretch starts further on, where
    A tⁿ + 2 B t²ⁿ = q_m = m q_pk. The current strain (t = 1) is past that onset when A + 2B > q_m, and
    the onset lies at t_m with t_mⁿ = 2 q_m / (A + √(A² + 8 q_m B)). Past it the strain is mapped back
    along the ray,

        f̃ = ρ exp(−c (ρⁿ A + ρ²ⁿ B)),   ρ = t_m + (1 − t_m)/β,

    the paper's f at the strain ρε times ρ: the ray force at t is the paper's at t_m + (t − t_m)/β, so
    the bond's work past the onset is β times the paper's, on every ray. With m = 1 f̃ is C¹ (the ray
    force is stationary at its peak on both sides); with m > 1 the ray force is continuous and its
    slope changes by the factor 1/β at the onset, as in a bilinear softening law. Before the onset
    f̃ = exp(−c q). For a bond without shear (B = 0), t_m = κ_m/κ. The root's argument is at least q_m²
    where the branch is taken, so bounding it there keeps the derivative finite at zero strain."""
    q_m = onset * peak_exponent(c, n)
    root = ufl.sqrt(ufl.max_value(normal**2 + 8 * q_m * shear, q_m**2))
    t_onset = (2 * q_m / (normal + root)) ** (1.0 / n)
    rho = t_onset + (1 - t_onset) / stretch
    rho_n = power(rho, n)
    stretched = rho * ufl.exp(-c * (rho_n * normal + rho_n**2 * shear))
    return ufl.conditional(ufl.gt(normal + 2 * shear, q_m), stretched, ufl.exp(-c * (normal + shear)))


def _integrity(eps_n, gamma, eps_t, eps_c, c, n, history=None, loading_ties=False, stretch=None,
               onset=BAND_ONSET, transition: float = 0.0):
    """f of one bond with its history (UFL; docs/design.md §3). The paper's law: f = exp(−c max(q, q_max))
    with the history κ_max = q_max^(1/n). With a crack band the history is the bond's damage
    d_max = 1 − f_min, and f = 1 − max(1 − f̃, d_max). Ties go to the history (the secant at a committed
    state) or, with loading_ties, to continued loading."""
    normal, shear = bond_parts(eps_n, gamma, eps_t, eps_c, n, transition)

    def worst(value, kept):
        if kept is None:
            return value
        if loading_ties:
            return ufl.conditional(ufl.ge(value, kept), value, kept)
        return ufl.max_value(value, kept)

    if stretch is None:
        return ufl.exp(-c * worst(normal + shear, None if history is None else power(history, n)))
    return 1 - worst(1 - band_integrity(normal, shear, c, n, stretch, onset), history)


def history_measures(eps, rule: SphereRule, eps_t, eps_c, c, n, stretch=None,
                     onset=BAND_ONSET, transition: float = 0.0) -> ufl.core.expr.Expr:
    """UFL vector, per direction of the rule, of what the history keeps the maximum of: the stretch
    κ = q^(1/n) for the paper's law, the damage 1 − f̃ with a crack band (`band_integrity`)."""
    values = []
    for xi in rule.directions:
        eps_n, gamma = bond_kinematics(eps, xi)
        if stretch is None:
            values.append(bond_exponent(eps_n, gamma, eps_t, eps_c, n, transition) ** (1.0 / n))
        else:
            parts = bond_parts(eps_n, gamma, eps_t, eps_c, n, transition)
            values.append(1 - band_integrity(*parts, c, n, stretch, onset))
    return ufl.as_vector(values)


def ray_peak_ratios(eps, rule: SphereRule, eps_t, eps_c, c, n, transition: float = 0.0) -> ufl.core.expr.Expr:
    """UFL vector of (A + 2B)/q_pk per direction: ≥ 1 once the bond's force along the ray through the
    strain has peaked (≥ m past the crack band's onset, `band_integrity`)."""
    values = []
    for xi in rule.directions:
        normal, shear = bond_parts(*bond_kinematics(eps, xi), eps_t, eps_c, n, transition)
        values.append((normal + 2 * shear) / peak_exponent(c, n))
    return ufl.as_vector(values)


def stress(eps, rule: SphereRule, E, nu, eps_t, eps_c, c, n, f_min=0.0, history=None, linear: bool = False,
           acting=None, loading_ties: bool = False, stretch=None, onset=BAND_ONSET, transition: float = 0.0):
    """VMIB stress for the UFL strain `eps`.

    history: UFL vector per direction of κ_max (the paper's law) or, with a crack band, of the damage
             d_max = 1 − f_min (`history_measures`); None: reversible, f from the current strain.
    linear:  f = 1 (the linear limit, which must reproduce isotropic elasticity exactly).
    acting:  strain the bond forces act on, with f still evaluated at `eps` (default `eps`):
             stress(ε(u), acting=ε(δu)) is the secant operator, linear in δu and positive definite
             for ν < 0.25 — the robust fallback when the consistent tangent is too indefinite.
    loading_ties: where a bond ties its history (every loading bond of a committed state)
             differentiate along continued loading instead of unloading. The values are the
             same; the tangent at a committed state becomes the one of continued loading (what
             dissipation control linearises) instead of the secant (what keeps Newton from a
             homogeneous softening state on the homogeneous branch under load control).
    stretch: the crack-band stretch β of the cell (`band_integrity`; a DG0 field or a number), or None:
             the paper's law; onset: where on each bond's branch it starts (`band_integrity`).
    transition: the width of ε_b's passage from ε_t to ε_c, in units of ε_t (`strain_scale`).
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
        kept = None if history is None else history[i]
        f = _integrity(eps_n, gamma, eps_t, eps_c, c, n, kept, loading_ties, stretch, onset, transition)
        sigma = sigma + float(w) * (f_min + (1 - f_min) * f) * bond
    return sigma


def dissipation(eps, rule: SphereRule, E, nu, eps_t, eps_c, c, n, f_min=0.0, history=None, stretch=None,
                onset=BAND_ONSET, transition: float = 0.0):
    """Energy density [J/m³] the bonds dissipate from their history to the trial state at `eps`:

        Σ_i w_i ψ_i(ε) (f_r,i(history) − f_r,i(trial)),   ψ = ½ (k ε_n² + r |γ|²),

    the energy a bond's integrity drop releases, with ψ at the end of the step (for a monotonic step
    an upper bound of ∫ ψ (−df)). Zero where no bond passes its history."""
    k, r = bond_stiffness(E, nu)
    total = 0
    for i, (xi, w) in enumerate(zip(rule.directions, rule.weights, strict=True)):
        eps_n, gamma = bond_kinematics(eps, xi)
        old = ufl.exp(-c * power(history[i], n)) if stretch is None else 1 - history[i]
        new = _integrity(eps_n, gamma, eps_t, eps_c, c, n, history[i], stretch=stretch, onset=onset,
                         transition=transition)
        psi = 0.5 * (k * eps_n**2 + r * ufl.dot(gamma, gamma))
        total = total + float(w) * psi * (1 - f_min) * (old - new)
    return total


def integrity(history: np.ndarray, rule: SphereRule, c: float, n: float, band: bool = False) -> np.ndarray:
    """Weighted fraction of intact bonds Σ w f / 4π per cell (1 intact, 0 fully broken), of the history
    κ_max (f = exp(−c κⁿ)) or, with a crack band, d_max (f = 1 − d)."""
    f = 1.0 - history if band else np.exp(-c * history**n)
    return f @ rule.weights / (4 * math.pi)


def crack_band_stretch(fracture_energy: float, width: np.ndarray, E: float, nu: float, eps_t: np.ndarray,
                       c: float, n: float, onset: float = BAND_ONSET) -> np.ndarray:
    """The stretch β of the bonds of a cell `width` [m] across its crack: under equal triaxial tension
    every bond stretches alike and a unit volume dissipates Σ_i w_i k ε_t² (w_pre + β w_post) =
    4π k ε_t² (w_pre + β w_post) to full separation, split at the band's `onset`
    (`separation_integrals`); β makes that G_f / h (the crack band of Bažant & Oh: a band one cell wide
    dissipates G_f per unit crack area; h from `materials.crack_band`)."""
    k, _ = bond_stiffness(E, nu)
    pre, post = separation_integrals(c, n, onset)
    return (fracture_energy / (4 * math.pi * k * eps_t**2 * width) - pre) / post


def separation_energy(E: float, nu: float, eps_t: float, c: float, n: float, part: str = "all",
                      onset: float = BAND_ONSET) -> float:
    """The energy per unit volume [J/m³] the paper's law (no stretch) dissipates under equal triaxial
    tension: 4π k ε_t² (w_pre + w_post) to full separation ("all"), or only the part before the crack
    band's `onset` ("pre", what no stretch can change: G_f / h must exceed it)."""
    k, _ = bond_stiffness(E, nu)
    pre, post = separation_integrals(c, n, onset)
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
    past the onset `band_onset` on its ray (m ≥ 1, m = 1 its ray peak) is stretched along its ray
    (`band_integrity`; the history is then the bonds' damage) so that a cell dissipates G_f / h_e to
    full separation under equal triaxial tension, h_e
    the cell's extent along its opening direction (`materials.crack_band`: followed until the cell's
    first bond peaks, then frozen; without the history, irreversible=False, the cell's width); β < 1
    steepens it. A mesh with a cell too thick for G_f in every direction (G_f / width at or below the
    energy its bonds dissipate before the onset, which no stretch changes) is refused when the law is
    built.
    assembly: one of ASSEMBLIES (docs/vmib_assembly.md measures both).
    """

    name = "vmib"

    def __init__(self, params: VMIBParameters, rule: SphereRule, irreversible: bool = True,
                 max_new_broken: int | None = None, weak_zone=None, weak_factor: float = 0.9,
                 cut_integrity: float = 0.01, fracture_energy: float | None = None,
                 band_onset: float = BAND_ONSET, assembly: str = DEFAULT_ASSEMBLY):
        params.check()
        self.assembly = check_choice("vmib-assembly", assembly, ASSEMBLIES)
        if fracture_energy is not None:
            check_finite_range("fracture-energy", fracture_energy, low=0.0, low_open=True, hint=" J/m²")
        self.fracture_energy = fracture_energy
        check_finite_range("band-onset", band_onset, low=1.0, high=MAX_BAND_ONSET)
        self.band_onset = band_onset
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
        names = ("E", "nu", "eps_t", "eps_c", "c", "n", "f_min", "eps_b_transition")
        return {name: float(getattr(p, name)) for name in names} | {
            "rule": self.rule.name, "fracture_energy": self.fracture_energy,
            "band_onset": self.band_onset if self.fracture_energy is not None else None}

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
        history = stretch = self.band = None
        if self.fracture_energy is not None:
            self.band = self._crack_band(domain, scale.x.array if self.weak_zone is not None else 1.0)
            stretch = self.band.stretch
        if self.irreversible:
            space = compat.dg0_space(domain, (self.rule.num_directions,))
            name = "bond_stretch_max" if self.band is None else "bond_damage_max"
            self.bond_history = fem.Function(space, name=name)
            history = self.bond_history

        transition = self.params.eps_b_transition

        def law(strain, **options):
            return stress(strain, self.rule, **k, history=history, stretch=stretch, onset=self.band_onset,
                          transition=transition, **options)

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
                        dissipation=dissipation(eps, self.rule, **k, history=history, stretch=stretch,
                                                onset=self.band_onset, transition=transition),
                        parameters=self.summary(), cell_stress=cell_stress)

    def _crack_band(self, domain, strength_scale) -> CrackBand:
        """The crack band of `domain` (collective): β per cell from its width across its opening and
        its strength scale; refuses a mesh with a cell too thick for the fracture energy."""
        p = self.params
        num_cells = len(compat.cell_vertex_coordinates(domain))
        eps_t = p.eps_t * np.broadcast_to(np.asarray(strength_scale, dtype=float), (num_cells,))

        def stretch_of(width: np.ndarray, cells: np.ndarray) -> np.ndarray:
            return crack_band_stretch(self.fracture_energy, width, p.E, p.nu, eps_t[cells], p.c, p.n,
                                      self.band_onset)

        def pre_density(scale: float) -> float:
            return separation_energy(p.E, p.nu, p.eps_t * scale, p.c, p.n, part="pre", onset=self.band_onset)

        return CrackBand(domain, self.fracture_energy, stretch_of, strength_scale, pre_density)


class BondHistory:
    """Step hooks of the VMIB law: bound the bonds newly past the peak, then keep the bonds' history.

    The history is the maximum per direction of `history_measures`: the stretch κ for the paper's law
    (a bond is past its peak at κ ≥ κ_pk), the damage 1 − f̃ with a crack band (a bond is past its peak
    once its ray force has peaked, `ray_peak_ratios` ≥ 1). Stateful: the history (one row of directions
    per cell) and, with a crack band, which cells have a bond past its peak and the band widths."""

    key = "law"

    def __init__(self, law: VMIB, domain, eps):
        self.law = law
        self.comm = domain.comm
        space = law.bond_history.function_space
        self.m = law.rule.num_directions
        self.n_owned = compat.owned_cells(domain)
        self.trial = fem.Function(space)
        self.integrity = fem.Function(compat.dg0_space(domain), name="bond_integrity")
        k = law.const
        band = law.band
        transition = law.params.eps_b_transition
        self.expr = compat.expression(history_measures(eps, law.rule, k["eps_t"], k["eps_c"], k["c"], k["n"],
                                                       None if band is None else band.stretch,
                                                       law.band_onset, transition), space)
        c, n = law.params.c, law.params.n
        if band is None:
            self.broken = (np.log(1e12) / c) ** (1 / n)           # κ at which f = 1e-12
            self.cut_level = (-np.log(law.cut_integrity) / c) ** (1 / n)
            return
        self.broken, self.cut_level = 1.0 - 1e-12, 1.0 - law.cut_integrity
        self.ratios = fem.Function(space)
        self.ratio_expr = compat.expression(ray_peak_ratios(eps, law.rule, k["eps_t"], k["eps_c"], k["c"],
                                                            k["n"], transition), space)
        self.peaked = np.zeros(len(self.integrity.x.array), dtype=bool)
        self.strain = fem.Function(compat.dg0_space(domain, (3, 3)))
        self.strain_expr = compat.expression(eps, self.strain.function_space)
        self.clamped = 0

    @property
    def peak(self) -> float:
        return peak_stretch(self.law.params.c, self.law.params.n)

    @property
    def history(self) -> np.ndarray:
        """The committed history, one row of directions per local cell (a view)."""
        return self.law.bond_history.x.array.reshape(-1, self.m)

    def _trial(self) -> np.ndarray:
        self.trial.interpolate(self.expr)
        return self.trial.x.array.reshape(-1, self.m)

    def _trial_past(self, trial: np.ndarray) -> np.ndarray:
        """Per local cell and direction: is the trial state (`trial`, its history measures) past the
        bond's peak?"""
        if self.law.band is None:
            return trial >= self.peak
        self.ratios.interpolate(self.ratio_expr)
        return self.ratios.x.array.reshape(-1, self.m) >= 1.0

    def _committed_past(self) -> np.ndarray:
        """Per local cell: has a bond of the committed state passed its peak?"""
        if self.law.band is None:
            return self.history.max(axis=1) >= self.peak
        return self.peaked

    def newly_past_peak(self) -> int:
        """Owned cells (global count) whose worst bond passes the peak in the current trial state."""
        fresh = self._trial_past(self._trial()).any(axis=1) & ~self._committed_past()
        return int(self.comm.allreduce(int(np.count_nonzero(fresh[: self.n_owned]))))

    def accept(self) -> tuple[bool, str]:
        return within_limit(self.newly_past_peak, self.law.max_new_broken, "newly past the bond peak",
                            "max_new_broken")

    def commit(self) -> None:
        history = self.law.bond_history.x.array
        trial = self._trial()
        if self.law.band is not None:
            self.peaked |= self._trial_past(trial).any(axis=1)
        np.maximum(history, trial.reshape(-1), out=history)
        if self.law.band is not None:
            self._follow_opening()
        self.update_integrity()

    def _follow_opening(self) -> None:
        """Move the crack band of the cells whose bonds are all before their peak to the committed
        strain's opening; warn when more cells soften with the clamped stretch."""
        self.strain.interpolate(self.strain_expr)
        self.law.band.update(self.strain.x.array.reshape(-1, 3, 3), self.peaked)
        clamped = self.law.band.clamped_softened(self.peaked)
        if clamped > self.clamped and self.comm.rank == 0:
            print(f"warning: {clamped} softening cells are thicker across their opening than "
                  f"fracture-energy = {self.law.fracture_energy:g} J/m² allows: they soften with the least "
                  f"stretch, {BETA_MIN}, and dissipate more than G_f (docs/design.md §3)", flush=True)
        self.clamped = clamped

    def update_integrity(self) -> None:
        """Refresh the DG0 output field Σ w f/4π (1 intact, 0 broken)."""
        c, n = self.law.params.c, self.law.params.n
        self.integrity.x.array[:] = integrity(self.history, self.law.rule, c, n, self.law.band is not None)

    def force(self) -> int:
        """Break the bonds past the peak in the worst cells of the current iterate (at most
        max_new_broken, default 1, cells chosen globally by their worst history measure, ties by
        original cell index)."""
        trial = self._trial()
        past = self._trial_past(trial)[: self.n_owned]
        trial = trial[: self.n_owned]
        history = self.history
        worst = trial.max(axis=1)
        intact = (history[: self.n_owned] < self.broken).all(axis=1)
        candidates = np.flatnonzero(past.any(axis=1) & intact)
        count = max(1, self.law.max_new_broken or 1)
        keys = compat.original_cell_index(self.law.domain)[candidates]
        offers = self.comm.allgather(list(zip(worst[candidates].tolist(), keys.tolist(), strict=True)))
        chosen = {key for _, key in _rank_with_ties([o for rank in offers for o in rank])[:count]}
        mine = candidates[np.isin(keys, list(chosen))]
        # the bonds of the chosen cells past the peak
        history[mine] = np.where(past[mine], self.broken, history[mine])
        self.law.bond_history.x.scatter_forward()
        if self.law.band is not None:
            self.peaked[mine] = True
        self.update_integrity()
        return len(chosen)

    def cut_candidates(self) -> tuple[np.ndarray, None]:
        """Owned cells whose worst bond has softened to the law's cut_integrity (f ≤ f_cut), for the
        EPM to cut (normals: None, i.e. along the most tensile principal strain)."""
        return np.flatnonzero(self.history[: self.n_owned].max(axis=1) >= self.cut_level), None

    def post_step(self) -> int:
        return 0

    def state(self) -> State:
        cells = {"bond_history": self.history}
        if self.law.band is not None:
            cells |= {"peaked": self.peaked.astype(np.int8)} | self.law.band.state()
        return State(cells=cells)

    def restore_state(self, state: State) -> None:
        self.law.bond_history.x.array[:] = state.cells["bond_history"].reshape(-1)
        self.law.bond_history.x.scatter_forward()
        if self.law.band is not None:
            self.peaked[:] = state.cells["peaked"].reshape(-1) > 0
            self.law.band.restore(state.cells)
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
