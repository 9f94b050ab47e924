"""Sphere quadrature rules (rockfrac_fx.sphere): claimed degrees, tightness, symmetry, provenance.

No dolfinx needed. Monomials are checked against the closed form
    ∫_S² x^a y^b z^c dΩ = 2 Γ((a+1)/2) Γ((b+1)/2) Γ((c+1)/2) / Γ((a+b+c+3)/2)   (all exponents even),
    0 otherwise.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rockfrac_fx import sphere
from rockfrac_fx.sphere import SphereRule, get_rule, product_rule, rule_names, rule_table

# Exactness tolerance, relative to max(1, |exact|) (|exact| <= 4π): the tables carry ~16 digits and a
# rule sums at most a few hundred O(1) terms, so round-off is ~1e-14; 1e-12 leaves a margin of 100
# while still catching a wrong digit anywhere in the first ~11 of a weight or node.
EXACT_TOL = 1e-12
# Tightness threshold: the degree+1 (even) monomial error must exceed this. Observed minima are
# ~1e-6 (product 12x24) and >= 6e-6 for the fixed rules, far above round-off, so 1e-8 separates
# "not exact" from round-off unambiguously.
TIGHT_TOL = 1e-8

PRODUCT_SIZES = [(1, 2), (2, 4), (3, 6), (4, 8), (5, 6), (3, 12), (8, 16), (10, 20), (12, 24), (7, None)]


def _all_rules() -> list[SphereRule]:
    return [get_rule(n) for n in rule_names()] + [product_rule(*s) for s in PRODUCT_SIZES]


ALL_RULES = _all_rules()
IDS = [r.name for r in ALL_RULES]


def exact_monomial(a: int, b: int, c: int) -> float:
    if a % 2 or b % 2 or c % 2:
        return 0.0
    return 2.0 * math.gamma((a + 1) / 2) * math.gamma((b + 1) / 2) * math.gamma((c + 1) / 2) / math.gamma(
        (a + b + c + 3) / 2
    )


def monomials(degree: int, even_only: bool = False):
    step = 2 if even_only else 1
    for a in range(0, degree + 1, step):
        for b in range(0, degree + 1 - a, step):
            c = degree - a - b
            if even_only and c % 2:
                continue
            yield a, b, c


def quad(dirs: np.ndarray, w: np.ndarray, a: int, b: int, c: int) -> float:
    return float(w @ (dirs[:, 0] ** a * dirs[:, 1] ** b * dirs[:, 2] ** c))


def rel_err(value: float, a: int, b: int, c: int) -> float:
    ex = exact_monomial(a, b, c)
    return abs(value - ex) / max(1.0, abs(ex))


@pytest.mark.parametrize("rule", ALL_RULES, ids=IDS)
def test_full_rule_exact_to_claimed_degree(rule: SphereRule) -> None:
    """Full rule (±ξ, w/2): every monomial of degree <= rule.degree within EXACT_TOL (see top)."""
    dirs, w = rule.full_rule()
    assert dirs.shape == (2 * rule.num_directions, 3)
    worst = max(
        (rel_err(quad(dirs, w, a, b, c), a, b, c), (a, b, c))
        for d in range(rule.degree + 1)
        for a, b, c in monomials(d)
    )
    assert worst[0] <= EXACT_TOL, f"{rule.name}: monomial {worst[1]} error {worst[0]:.2e}"


@pytest.mark.parametrize("rule", ALL_RULES, ids=IDS)
def test_half_rule_exact_for_even_monomials(rule: SphereRule) -> None:
    """Stored half rule used directly: every even monomial of degree <= rule.degree within EXACT_TOL."""
    worst = max(
        (rel_err(quad(rule.directions, rule.weights, a, b, c), a, b, c), (a, b, c))
        for d in range(0, rule.degree + 1, 2)
        for a, b, c in monomials(d, even_only=True)
    )
    assert worst[0] <= EXACT_TOL, f"{rule.name}: monomial {worst[1]} error {worst[0]:.2e}"


@pytest.mark.parametrize("rule", ALL_RULES, ids=IDS)
def test_claimed_degree_is_tight(rule: SphereRule) -> None:
    """Some even monomial of degree degree+1 (degree+2 if that is odd) has error > TIGHT_TOL (see top)."""
    d = rule.degree + 1 if (rule.degree + 1) % 2 == 0 else rule.degree + 2
    dirs, w = rule.full_rule()
    worst = max(rel_err(quad(dirs, w, a, b, c), a, b, c) for a, b, c in monomials(d, even_only=True))
    assert worst > TIGHT_TOL, f"{rule.name} integrates all degree-{d} monomials: degree is not tight"


@pytest.mark.parametrize("rule", ALL_RULES, ids=IDS)
def test_geometry_and_weights(rule: SphereRule) -> None:
    """Unit directions (1e-14: a few ulps after sqrt), no two stored directions equal or opposite
    (|ξ_i·ξ_j| < 1 − 1e-9: distinct nodes of these rules are at least ~1e-2 apart, so a real ± pair
    would show |cos| = 1 to round-off), weights positive and summing to 4π (1e-13 relative: round-off
    of a sum of <= 300 terms)."""
    d, w = rule.directions, rule.weights
    assert d.shape == (rule.num_directions, 3) and w.shape == (rule.num_directions,)
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(w))
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, rtol=0, atol=1e-14)
    cos = np.abs(d @ d.T)
    np.fill_diagonal(cos, 0.0)
    assert cos.max() < 1.0 - 1e-9, f"{rule.name}: two stored directions are equal or opposite"
    assert np.all(w > 0.0)
    assert abs(w.sum() - 4.0 * math.pi) <= 1e-13 * 4.0 * math.pi
    assert not d.flags.writeable and not w.flags.writeable
    assert rule.source


EXPECTED = {
    "bazant-oh-21": (21, 9),
    "bazant-oh-33": (33, 11),
    "bazant-oh-37": (37, 11),
    "lebedev-6": (3, 3),
    "lebedev-14": (7, 5),
    "lebedev-26": (13, 7),
    "lebedev-38": (19, 9),
    "lebedev-50": (25, 11),
    "lebedev-86": (43, 15),
    "lebedev-110": (55, 17),
    "lebedev-146": (73, 19),
}


def test_rule_names_counts_and_degrees() -> None:
    """Shipped names, stored-direction counts (half the full point count) and degrees, exactly."""
    assert rule_names() == list(EXPECTED)
    for name, (m, degree) in EXPECTED.items():
        rule = get_rule(name)
        assert (rule.name, rule.num_directions, rule.degree) == (name, m, degree)
        if name.startswith("lebedev-"):
            assert 2 * rule.num_directions == int(name.split("-")[1])
    assert get_rule("lebedev-50") is get_rule("lebedev-50")  # cached, read-only


def test_rule_table_is_json_ready() -> None:
    rows = rule_table()
    assert [r["name"] for r in rows] == rule_names()
    for r in rows:
        assert set(r) == {"name", "directions", "degree"}
        assert (r["directions"], r["degree"]) == EXPECTED[r["name"]]
    assert json.loads(json.dumps(rows)) == rows


@pytest.mark.parametrize("n_theta,n_phi", PRODUCT_SIZES)
def test_product_rule_name_and_degree(n_theta: int, n_phi: int | None) -> None:
    """Degree formula min(2 n_theta − 1, n_phi − 1); its exactness/tightness is checked above."""
    rule = product_rule(n_theta, n_phi)
    n_phi = 2 * n_theta if n_phi is None else n_phi
    assert rule.name == f"product-{n_theta}x{n_phi}"
    assert rule.degree == min(2 * n_theta - 1, n_phi - 1)
    assert rule.num_directions * 2 == n_theta * n_phi
    assert get_rule(rule.name).name == rule.name


@pytest.mark.parametrize("args", [(0, 2), (3, 7), (3, 0), (2.5, 4)])
def test_product_rule_rejects_bad_sizes(args: tuple) -> None:
    with pytest.raises(ValueError, match="n_theta|n_phi"):
        product_rule(*args)


@pytest.mark.parametrize("name", ["bogus", "lebedev-74", "bazant-oh-61", "Lebedev-50", "product-3x7"])
def test_get_rule_bad_name(name: str) -> None:
    """Unknown or deliberately unshipped names: ValueError naming 'rule' and listing every allowed name."""
    with pytest.raises(ValueError) as info:
        get_rule(name)
    msg = str(info.value)
    assert "rule" in msg
    for allowed in rule_names():
        assert allowed in msg
    assert "product-<n_theta>x<n_phi>" in msg


def test_unshipped_rules_are_explained() -> None:
    for name in ("lebedev-74", "bazant-oh-61"):
        with pytest.raises(ValueError, match="not shipped"):
            get_rule(name)


def test_bazant_oh_values_match_published_table() -> None:
    """Shipped Bažant–Oh parameters equal the published 12-digit table to 1e-12 (the polishing changed
    them by <= 2e-13), so the rules are the cited ones, made exact to double precision."""
    for name, published in sphere._BAZANT_OH_PUBLISHED.items():
        _, shipped = sphere._BAZANT_OH[name]
        assert [o[0] for o in shipped] == [o[0] for o in published]
        for (_, p_ship, v_ship), (_, p_pub, v_pub) in zip(shipped, published, strict=True):
            np.testing.assert_allclose(p_ship, p_pub, rtol=0, atol=1e-12)
            assert abs(v_ship - v_pub) <= 1e-12
        # the published table itself sums to 4π only to ~1e-11 (21 points: 4π(1 - 1e-12)), which is
        # why the shipped values were polished; 1e-10 confirms it is the same rule
        _, w = sphere._expand(published)
        assert abs(w.sum() - 4 * math.pi) < 1e-10


def test_lebedev_matches_scipy() -> None:
    """Expanded Lebedev rules equal scipy.integrate.lebedev_rule point for point (1e-14: both come from
    the same 16-digit Laikov parameters; observed difference is 0)."""
    integrate = pytest.importorskip("scipy.integrate")
    if not hasattr(integrate, "lebedev_rule"):
        pytest.skip("scipy < 1.15 has no lebedev_rule")
    for name in rule_names():
        if not name.startswith("lebedev-"):
            continue
        rule = get_rule(name)
        x, w = integrate.lebedev_rule(rule.degree)
        x = np.asarray(x).T
        assert x.shape[0] == 2 * rule.num_directions
        dirs, wf = rule.full_rule()
        for p, wp in zip(dirs, wf, strict=True):
            k = int(np.argmin(np.linalg.norm(x - p, axis=1)))
            assert np.linalg.norm(x[k] - p) <= 1e-14
            assert abs(w[k] - wp) <= 1e-14


def test_linear_bond_tensor_identities() -> None:
    """Degree-4 moments used by the VMIB linear limit: ∫ξ_iξ_j = 4π/3 δ_ij and
    ∫ξ_iξ_jξ_kξ_l = 4π/15 (δ_ijδ_kl + δ_ikδ_jl + δ_ilδ_jk), for every rule of degree >= 4 (1e-13 abs)."""
    eye = np.eye(3)
    iso4 = (
        np.einsum("ij,kl->ijkl", eye, eye) + np.einsum("ik,jl->ijkl", eye, eye)
        + np.einsum("il,jk->ijkl", eye, eye)
    )
    for rule in ALL_RULES:
        if rule.degree < 4:
            continue
        d, w = rule.directions, rule.weights
        m2 = np.einsum("q,qi,qj->ij", w, d, d)
        m4 = np.einsum("q,qi,qj,qk,ql->ijkl", w, d, d, d, d)
        np.testing.assert_allclose(m2, 4 * math.pi / 3 * eye, rtol=0, atol=1e-13)
        np.testing.assert_allclose(m4, 4 * math.pi / 15 * iso4, rtol=0, atol=1e-13)
