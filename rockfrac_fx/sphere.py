"""Centrally symmetric quadrature rules on the unit sphere S² (VMIB bond directions, docs/design.md §4).

The VMIB integrand is even in the bond direction ξ, so every rule here is centrally symmetric and is
stored as ONE direction of each ± pair with its weight doubled: for every even function g,

    ∫_S² g dΩ ≈ Σ_i w_i g(ξ_i),   Σ_i w_i = 4π.

The full rule is recovered as {±ξ_i} with weights w_i / 2 (`SphereRule.full_rule`); it integrates every
polynomial of degree <= `SphereRule.degree` exactly (odd ones vanish by symmetry).

All fixed rules are invariant under the octahedral group O_h and are stored compactly as O_h orbit
generators (the notation of Lebedev and of Laikov's code), expanded by `_orbit`:

    a1: (1, 0, 0)                      6 points    (3 stored)
    a2: (0, 1, 1)/√2                  12 points    (6 stored)
    a3: (1, 1, 1)/√3                   8 points    (4 stored)
    b:  (l, l, m),  m = √(1 − 2l²)    24 points   (12 stored)
    c:  (p, q, 0),  q = √(1 − p²)     24 points   (12 stored)
    d:  (r, s, t),  t = √(1 − r² − s²) 48 points   (24 stored)

each with the weight `v` of one point of the full rule normalised so that the full rule sums to 1
(stored weight = 2 · 4π · v).

Sources
-------
* Bažant–Oh rules: Z.P. Bažant and B.H. Oh, "Efficient numerical integration on the surface of a sphere",
  ZAMM 66(1):37-49, 1986, doi:10.1002/zamm.19860660108 (21-point degree-9, 33- and 37-point degree-11
  formulas with orthogonal symmetry, tabulated as half rules). The 12-digit table values
  (`_BAZANT_OH_PUBLISHED`, as reproduced in the microplane-model codes that use these rules) satisfy
  the moment equations only to ~1e-11, so the shipped values were polished once by a minimum-norm
  Gauss-Newton iteration on the moment equations, started from the published values; the largest
  change is 1.9e-13 (tests/test_sphere.py checks both the moments and the closeness to the table).
  The widely copied 61-point Bažant–Oh weights integrate only to degree 5 and are not shipped.
* Lebedev rules: V.I. Lebedev and D.N. Laikov, "A quadrature formula for the sphere of the 131st
  algebraic order of accuracy", Doklady Mathematics 59(3):477-481, 1999 (orbit parameters as in
  Laikov's generator code), going back to V.I. Lebedev, "Quadratures on a sphere", USSR Comput. Math.
  Math. Phys. 16(2):10-24, 1976. The expanded points are identical to `scipy.integrate.lebedev_rule`
  (SciPy >= 1.15), which the tests cross-check when SciPy is available; SciPy is not needed here.
  Lebedev-74 is NOT shipped: its a3 orbit has a negative weight (v = −0.0296), and a negative bond
  weight makes the damaged VMIB secant stiffness meaningless.
* Product rules: Gauss-Legendre in cos θ times the trapezoidal rule in φ (the classical product Gauss
  rule, e.g. A.H. Stroud, "Approximate Calculation of Multiple Integrals", Prentice-Hall, 1971).
"""

from __future__ import annotations

import functools
import itertools
import math
import re
from dataclasses import dataclass

import numpy as np

__all__ = ["SphereRule", "get_rule", "product_rule", "rule_names", "rule_table"]

FOUR_PI = 4.0 * math.pi


@dataclass(frozen=True, eq=False)
class SphereRule:
    """A centrally symmetric sphere rule stored as one direction per ± pair with doubled weight."""

    name: str
    directions: np.ndarray  # (m, 3) unit vectors, one per ± pair
    weights: np.ndarray  # (m,), positive, sum 4π, already doubled
    degree: int  # largest d such that every polynomial of degree <= d is integrated exactly
    source: str  # citation

    def __post_init__(self) -> None:
        d = np.asarray(self.directions, dtype=np.float64)
        w = np.asarray(self.weights, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3 or w.shape != (d.shape[0],):
            raise ValueError(f"sphere rule {self.name!r}: directions must be (m, 3) and weights (m,)")
        d = d.copy()
        w = w.copy()
        d.flags.writeable = False
        w.flags.writeable = False
        object.__setattr__(self, "directions", d)
        object.__setattr__(self, "weights", w)

    @property
    def num_directions(self) -> int:
        """Number of stored directions (half the number of points of the full rule)."""
        return int(self.directions.shape[0])

    def full_rule(self) -> tuple[np.ndarray, np.ndarray]:
        """The full (non-halved) rule: directions ±ξ_i, (2m, 3), and weights w_i/2, (2m,)."""
        return (
            np.concatenate([self.directions, -self.directions]),
            np.concatenate([self.weights, self.weights]) / 2.0,
        )


# --------------------------------------------------------------------------------------------------
# Octahedral orbits
# --------------------------------------------------------------------------------------------------

# (orbit kind, generator parameters, weight of one point of the full rule normalised to total 1)
_Orbit = tuple[str, tuple[float, ...], float]

_ORBIT_SIZE = {"a1": 6, "a2": 12, "a3": 8, "b": 24, "c": 24, "d": 48}


def _orbit(kind: str, params: tuple[float, ...]) -> np.ndarray:
    """One representative of each ± pair of the O_h orbit of a generator, shape (size/2, 3)."""
    if kind == "a1":
        base = (1.0, 0.0, 0.0)
    elif kind == "a2":
        s = math.sqrt(0.5)
        base = (0.0, s, s)
    elif kind == "a3":
        s = math.sqrt(1.0 / 3.0)
        base = (s, s, s)
    elif kind == "b":
        (ll,) = params
        base = (ll, ll, math.sqrt(1.0 - 2.0 * ll * ll))
    elif kind == "c":
        (p,) = params
        base = (p, math.sqrt(1.0 - p * p), 0.0)
    elif kind == "d":
        r, s = params
        base = (r, s, math.sqrt(1.0 - r * r - s * s))
    else:
        raise ValueError(f"unknown octahedral orbit kind {kind!r}")
    points: dict[tuple[float, ...], None] = {}
    for perm in itertools.permutations(base):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            points[tuple(s * c + 0.0 for s, c in zip(signs, perm, strict=True))] = None  # +0.0: no -0.0
    if len(points) != _ORBIT_SIZE[kind]:
        raise ValueError(f"orbit {kind}{params} has {len(points)} points, expected {_ORBIT_SIZE[kind]}")
    # keep the member of each ± pair whose first nonzero coordinate is positive
    half = [p for p in points if next(c for c in p if c != 0.0) > 0.0]
    return np.array(half, dtype=np.float64)


def _expand(orbits: tuple[_Orbit, ...]) -> tuple[np.ndarray, np.ndarray]:
    dirs = []
    weights = []
    for kind, params, v in orbits:
        half = _orbit(kind, params)
        dirs.append(half)
        weights.append(np.full(half.shape[0], 2.0 * FOUR_PI * v))
    return np.vstack(dirs), np.concatenate(weights)


# --------------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------------

_BO_SOURCE = (
    "Z.P. Bazant and B.H. Oh, Efficient numerical integration on the surface of a sphere, "
    "ZAMM 66(1):37-49, 1986, doi:10.1002/zamm.19860660108 ({n}-point formula, orthogonal symmetry; "
    "published 12-digit values polished to double precision on the moment equations, change <= 2e-13)"
)
_LEBEDEV_SOURCE = (
    "V.I. Lebedev and D.N. Laikov, A quadrature formula for the sphere of the 131st algebraic order "
    "of accuracy, Doklady Mathematics 59(3):477-481, 1999 ({n}-point rule; = scipy.integrate.lebedev_rule)"
)

# Bažant & Oh (1986) half-rule tables as published (12 digits; weights sum to 1/2 over the half rule,
# i.e. they are the per-point weights of the full rule normalised to total 1). Provenance only: the
# shipped values are `_BAZANT_OH` below.
_BAZANT_OH_PUBLISHED: dict[str, tuple[_Orbit, ...]] = {
    "bazant-oh-21": (
        ("a1", (), 0.0265214244093),
        ("a2", (), 0.0199301476312),
        ("b", (0.387907304067,), 0.0250712367487),  # (l, l, m), m = 0.836095596749
    ),
    "bazant-oh-33": (
        ("a1", (), 0.00985353993433),
        ("a2", (), 0.0162969685886),
        ("c", (0.357537045978,), 0.0134788844008),  # (p, q, 0), q = 0.933898956394
        ("b", (0.437263676092,), 0.0175759129880),  # (l, l, m), m = 0.785875915868
    ),
    "bazant-oh-37": (
        ("a1", (), 0.0107238857303),
        ("a2", (), 0.0211416095198),
        ("a3", (), 0.0188482309508),
        ("c", (0.308951267775,), 0.00535505590837),  # (p, q, 0), q = 0.951077869651
        ("b", (0.335154591939,), 0.0167770909156),  # (l, l, m), m = 0.88053551831
    ),
}

# The same tables polished to double precision (see the module docstring).
_BAZANT_OH: dict[str, tuple[int, tuple[_Orbit, ...]]] = {
    "bazant-oh-21": (
        9,
        (
            ("a1", (), 0.02652142440931902),
            ("a2", (), 0.01993014763119958),
            ("b", (0.3879073040668082,), 0.02507123674873716),
        ),
    ),
    "bazant-oh-33": (
        11,
        (
            ("a1", (), 0.009853539934305202),
            ("a2", (), 0.016296968588564487),
            ("c", (0.35753704597800207,), 0.013478884400811327),
            ("b", (0.43726367609211836,), 0.01757591298799683),
        ),
    ),
    "bazant-oh-37": (
        11,
        (
            ("a1", (), 0.010723885730279213),
            ("a2", (), 0.02114160951977582),
            ("a3", (), 0.01884823095077745),
            ("c", (0.308951267775002,), 0.0053550559084106965),
            ("b", (0.3351545919389858,), 0.01677709091553915),
        ),
    ),
}

# Lebedev–Laikov orbit parameters (full-sphere point weights normalised to total 1).
_LEBEDEV: dict[int, tuple[int, tuple[_Orbit, ...]]] = {
    6: (3, (("a1", (), 0.1666666666666667),)),
    14: (5, (("a1", (), 0.06666666666666667), ("a3", (), 0.075))),
    26: (
        7,
        (
            ("a1", (), 0.04761904761904762),
            ("a2", (), 0.0380952380952381),
            ("a3", (), 0.03214285714285714),
        ),
    ),
    38: (
        9,
        (
            ("a1", (), 0.009523809523809524),
            ("a3", (), 0.03214285714285714),
            ("c", (0.4597008433809831,), 0.02857142857142857),
        ),
    ),
    50: (
        11,
        (
            ("a1", (), 0.0126984126984127),
            ("a2", (), 0.02257495590828924),
            ("a3", (), 0.02109375),
            ("b", (0.3015113445777636,), 0.02017333553791887),
        ),
    ),
    86: (
        15,
        (
            ("a1", (), 0.01154401154401154),
            ("a3", (), 0.01194390908585628),
            ("b", (0.3696028464541502,), 0.0111105557106034),
            ("b", (0.6943540066026664,), 0.01187650129453714),
            ("c", (0.3742430390903412,), 0.01181230374690448),
        ),
    ),
    110: (
        17,
        (
            ("a1", (), 0.003828270494937162),
            ("a3", (), 0.009793737512487512),
            ("b", (0.1851156353447362,), 0.008211737283191111),
            ("b", (0.6904210483822922,), 0.009942814891178103),
            ("b", (0.3956894730559419,), 0.009595471336070963),
            ("c", (0.4783690288121502,), 0.009694996361663028),
        ),
    ),
    146: (
        19,
        (
            ("a1", (), 0.0005996313688621381),
            ("a2", (), 0.007372999718620756),
            ("a3", (), 0.007210515360144488),
            ("b", (0.6764410400114264,), 0.007116355493117555),
            ("b", (0.4174961227965453,), 0.006753829486314477),
            ("b", (0.1574676672039082,), 0.007574394159054034),
            ("d", (0.1403553811713183, 0.4493328323269557), 0.006991087353303262),
        ),
    ),
}

# name -> (degree, orbits, source), in the order `rule_names` lists them
_SPECS: dict[str, tuple[int, tuple[_Orbit, ...], str]] = {}
for _name, (_deg, _orbits) in _BAZANT_OH.items():
    _SPECS[_name] = (_deg, _orbits, _BO_SOURCE.format(n=_name.rsplit("-", 1)[1]))
for _n, (_deg, _orbits) in _LEBEDEV.items():
    _SPECS[f"lebedev-{_n}"] = (_deg, _orbits, _LEBEDEV_SOURCE.format(n=_n))
del _name, _n, _deg, _orbits

_NOT_SHIPPED = {
    "lebedev-74": "it has a negative weight (a3 orbit), unusable for VMIB bond integration",
    "bazant-oh-61": "its widely copied weights integrate only to degree 5 (docs/design.md §4)",
}

_PRODUCT_RE = re.compile(r"product-(\d+)x(\d+)")


def rule_names() -> list[str]:
    """Names of the fixed rules accepted by `get_rule` (product rules are 'product-<n_theta>x<n_phi>')."""
    return list(_SPECS)


def _allowed() -> str:
    return ", ".join(rule_names()) + ", product-<n_theta>x<n_phi> (n_phi even)"


@functools.cache
def _fixed_rule(name: str) -> SphereRule:
    degree, orbits, source = _SPECS[name]
    directions, weights = _expand(orbits)
    return SphereRule(name=name, directions=directions, weights=weights, degree=degree, source=source)


def get_rule(name: str) -> SphereRule:
    """The sphere rule called `name` (see `rule_names`, or 'product-<n_theta>x<n_phi>')."""
    if name in _SPECS:
        return _fixed_rule(name)
    m = _PRODUCT_RE.fullmatch(name) if isinstance(name, str) else None
    if m:
        try:
            return product_rule(int(m.group(1)), int(m.group(2)))
        except ValueError as err:
            raise ValueError(f"rule={name!r}: {err}; allowed rule names: {_allowed()}") from err
    reason = f" ({name} is not shipped: {_NOT_SHIPPED[name]})" if name in _NOT_SHIPPED else ""
    raise ValueError(f"rule={name!r} is not a known sphere rule{reason}; allowed rule names: {_allowed()}")


@functools.cache
def _product_rule(n_theta: int, n_phi: int) -> SphereRule:
    z, wz = np.polynomial.legendre.leggauss(n_theta)
    phi = 2.0 * math.pi * np.arange(n_phi) / n_phi
    wphi = 2.0 * math.pi / n_phi
    dirs = []
    weights = []
    for i in range(n_theta):
        # Gauss-Legendre nodes are symmetric: keep z > 0 with all φ, and on z = 0 (odd n_theta) keep
        # φ in [0, π) -- its antipode φ + π is a node because n_phi is even.
        if 2 * i + 1 < n_theta:
            continue
        zi = 0.0 if 2 * i + 1 == n_theta else float(z[i])
        ph = phi[: n_phi // 2] if zi == 0.0 else phi
        s = math.sqrt(max(0.0, 1.0 - zi * zi))
        dirs.append(np.column_stack([s * np.cos(ph), s * np.sin(ph), np.full(ph.shape, zi)]))
        weights.append(np.full(ph.shape, 2.0 * wz[i] * wphi))
    degree = min(2 * n_theta - 1, n_phi - 1)
    return SphereRule(
        name=f"product-{n_theta}x{n_phi}",
        directions=np.vstack(dirs),
        weights=np.concatenate(weights),
        degree=degree,
        source="Gauss-Legendre in cos(theta) x trapezoid in phi (product Gauss rule, e.g. A.H. Stroud, "
        "Approximate Calculation of Multiple Integrals, 1971), halved by central symmetry",
    )


def product_rule(n_theta: int, n_phi: int | None = None) -> SphereRule:
    """Gauss-Legendre (n_theta nodes in cos θ) × trapezoid (n_phi nodes in φ, even; default 2·n_theta).

    Exact to degree min(2·n_theta − 1, n_phi − 1); stored as the upper hemisphere with doubled weights.
    """
    if n_phi is None:
        n_phi = 2 * n_theta
    if isinstance(n_theta, bool) or not isinstance(n_theta, int | np.integer) or n_theta < 1:
        raise ValueError(f"n_theta must be an integer >= 1, got {n_theta!r}")
    if isinstance(n_phi, bool) or not isinstance(n_phi, int | np.integer) or n_phi < 2 or n_phi % 2:
        raise ValueError(f"n_phi must be an even integer >= 2 (central symmetry), got {n_phi!r}")
    return _product_rule(int(n_theta), int(n_phi))


def rule_table() -> list[dict]:
    """One row per fixed rule: {"name", "directions" (stored count), "degree"} (for --list-rules)."""
    rows = []
    for name in rule_names():
        rule = get_rule(name)
        rows.append({"name": name, "directions": rule.num_directions, "degree": rule.degree})
    return rows
