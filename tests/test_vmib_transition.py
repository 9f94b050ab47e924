"""The ε_b transition of the VMIB law (`vmib.strain_scale`): the paper's switch where it is off, a C¹
passage from ε_t to ε_c over w ε_t of compression where it is on, against a numpy evaluation of the
bond sum written from docs/design.md §3."""

import numpy as np
import pytest

from rockfrac_fx.materials import vmib
from rockfrac_fx.point import vmib_point
from rockfrac_fx.sphere import get_rule

RULE = "bazant-oh-21"
WIDTH = 0.1


def numpy_strain_scale(eps_n: np.ndarray, p: vmib.VMIBParameters) -> np.ndarray:
    """ε_b from its definition: ε_t at ε_n ≥ 0, ε_c at ε_n ≤ −w ε_t, ε_t + (ε_c − ε_t)(3s² − 2s³) with
    s = −ε_n/(w ε_t) between (the switch where w = 0)."""
    if p.eps_b_transition == 0.0:
        return np.where(eps_n >= 0, p.eps_t, p.eps_c)
    s = np.clip(-eps_n / (p.eps_b_transition * p.eps_t), 0.0, 1.0)
    return p.eps_t + (p.eps_c - p.eps_t) * s * s * (3 - 2 * s)


def numpy_stress(eps: np.ndarray, p: vmib.VMIBParameters) -> np.ndarray:
    """The reversible VMIB stress Σ w f_r [k ε_n ξ⊗ξ + r sym(ξ⊗γ)], f = exp(−c q), bond by bond."""
    rule = get_rule(RULE)
    k, r = vmib.bond_stiffness(p.E, p.nu)
    sigma = np.zeros((3, 3))
    for xi, w in zip(rule.directions, rule.weights, strict=True):
        eps_n = xi @ eps @ xi
        gamma = eps @ xi - eps_n * xi
        eps_b = numpy_strain_scale(np.array(eps_n), p)
        q = (abs(eps_n) / eps_b) ** p.n + (gamma @ gamma / eps_b**2) ** p.n
        f = p.f_min + (1 - p.f_min) * np.exp(-p.c * q)
        shear = 0.5 * (np.outer(xi, gamma) + np.outer(gamma, xi))
        sigma += w * f * (k * eps_n * np.outer(xi, xi) + r * shear)
    return sigma


def sheared(eps_n: float, p: vmib.VMIBParameters, shear: float = 0.9) -> np.ndarray:
    """A strain whose first rule direction ξ has normal strain `eps_n` and shear |γ| = shear ε_t."""
    xi = np.asarray(get_rule(RULE).directions[0], dtype=float)
    t = np.cross(xi, [0.3, 0.5, 0.8])
    t /= np.linalg.norm(t)
    return eps_n * np.outer(xi, xi) + shear * p.eps_t * (np.outer(xi, t) + np.outer(t, xi))


def laws(width: float):
    p = vmib.VMIBParameters(eps_b_transition=width)
    return p, vmib_point(p, RULE, irreversible=False)


@pytest.mark.serial
@pytest.mark.parametrize("width", [0.0, WIDTH])
@pytest.mark.parametrize("fraction", [-2.0, -1.0, -0.5, -0.1, 0.0, 0.5])
def test_stress_is_the_bond_sum_of_its_definition(width, fraction):
    """The compiled UFL stress equals the numpy bond sum to 1e-12 of its norm (round-off of 21 terms),
    for a bond inside the transition (−w ε_t < ε_n < 0), at its ends and outside it, on and off."""
    p, law = laws(width)
    eps = sheared(fraction * WIDTH * p.eps_t, p)
    expected = numpy_stress(eps, p)
    np.testing.assert_allclose(law.stress(eps), expected, rtol=0, atol=1e-12 * np.abs(expected).max())


@pytest.mark.serial
def test_transition_changes_nothing_outside_its_width():
    """Where no bond has −w ε_t < ε_n < 0 the transition is the switch to round-off: under uniaxial
    tensile strain every bond has ε_n ≥ 0 (those across the axis exactly 0, where both give ε_t), and
    under an equal triaxial compression of 3 ε_t every bond has ε_n = −3 ε_t."""
    off, on = laws(0.0)[1], laws(WIDTH)[1]
    p = vmib.VMIBParameters()
    for eps in (np.diag([0.8 * p.eps_t, 0.0, 0.0]), -3 * p.eps_t * np.eye(3)):
        s = off.stress(eps)
        np.testing.assert_allclose(on.stress(eps), s, rtol=0, atol=1e-14 * np.abs(s).max())


@pytest.mark.serial
def test_the_switch_jumps_and_the_transition_does_not():
    """Across ε_n = 0 of the sheared bond (|γ| = 0.9 ε_t) the switch's stress jumps by the bond's
    closed-form step w_ξ (f(ε_t) − f(ε_c)) r sym(ξ⊗γ) (to 4 E h: the other bonds' stress moves by at
    most twice the largest elastic stiffness times 2h);
    with the transition the difference over ±h is within that bound, and O(h): it falls tenfold (to
    1 %) when h does."""
    p0, off = laws(0.0)
    xi = np.asarray(get_rule(RULE).directions[0], dtype=float)
    w = get_rule(RULE).weights[0]
    _, r = vmib.bond_stiffness(p0.E, p0.nu)
    h = 1e-9 * p0.eps_t
    jump = off.stress(sheared(h, p0)) - off.stress(sheared(-h, p0))
    gamma = sheared(0.0, p0) @ xi
    g2 = gamma @ gamma
    f_t, f_c = (np.exp(-p0.c * (g2 / eps_b**2) ** p0.n) for eps_b in (p0.eps_t, p0.eps_c))
    step = w * (1 - p0.f_min) * (f_t - f_c) * r * 0.5 * (np.outer(xi, gamma) + np.outer(gamma, xi))
    assert np.abs(step).max() > 1e5 * 4 * p0.E * h            # a jump, far above that bound
    np.testing.assert_allclose(jump, step, rtol=0, atol=4 * p0.E * h)
    p1, on = laws(WIDTH)
    diffs = [np.abs(on.stress(sheared(d, p1)) - on.stress(sheared(-d, p1))).max()
             for d in (h, 1e-3 * p1.eps_t, 1e-4 * p1.eps_t)]
    assert diffs[0] <= 4 * p1.E * h
    assert diffs[1] / diffs[2] == pytest.approx(10.0, rel=0.01)


@pytest.mark.serial
@pytest.mark.parametrize("fraction", [-0.9, -0.5, -0.1])
def test_tangent_is_the_derivative_inside_the_transition(fraction):
    """The compiled tangent against central differences of the stress (step 1e-6 ε_t, error O(step²)
    of a smooth stress) to 1e-5 of its largest entry, with the bond inside the transition."""
    p, law = laws(WIDTH)
    eps = sheared(fraction * WIDTH * p.eps_t, p)
    C = law.tangent(eps)
    d = 1e-6 * p.eps_t
    for i, j in ((0, 0), (0, 1), (1, 2)):
        e = np.zeros((3, 3))
        e[i, j] = e[j, i] = d / 2 if i != j else d
        fd = (law.stress(eps + e) - law.stress(eps - e)) / (2 * d)
        along = 0.5 * (C[:, :, i, j] + C[:, :, j, i])      # dσ/dd along the symmetric perturbation
        np.testing.assert_allclose(along, fd, rtol=0, atol=1e-5 * np.abs(C).max())
