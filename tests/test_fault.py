"""The fault-plane fit (rockfrac_fx.epm.fault): numpy only, host-testable.

Tolerances. Points are drawn uniformly on a square of side L = 2 in the plane (in-plane standard
deviation s = L/√12 ≈ 0.577 along both in-plane axes) and moved along the normal by Gaussian noise of
standard deviation σ. For isotropic noise the total-least-squares normal is consistent, and its
direction error is, to first order, two independent in-plane tilts of standard error
SE = σ / (s √k) rad each (the regression slope of the offsets against one in-plane coordinate). The dip
moves by the tilt along the dip direction (one component, |error| ≤ 5 SE with probability 1 − 6e-7),
or, at 0°, by the tilt's magnitude (Rayleigh: ≤ 5 SE with probability 1 − e^-12.5 ≈ 1 − 4e-6); the
second-order bias is O((σ/s)²) ≈ 3e-4 rad² for σ = 0.01, negligible. The tests use 5 SE and a fixed
seed. "Exact" results (constructed distances, no noise) are held to 1e-12, a margin of ~1e4 over the
rounding of a few float64 operations on O(1) coordinates.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from rockfrac_fx.epm.fault import BAND_CELLS, FaultFit, fit_plane

EXACT = 1e-12
SIDE = 2.0
SPREAD = SIDE / math.sqrt(12.0)


def plane_frame(dip_deg: float, azimuth_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit normal of the plane of dip `dip_deg` whose normal points in plan view to `azimuth_deg`
    (n_z ≥ 0), and two in-plane unit vectors (strike, dip line)."""
    d, a = math.radians(dip_deg), math.radians(azimuth_deg)
    n = np.array([math.sin(d) * math.cos(a), math.sin(d) * math.sin(a), math.cos(d)])
    strike = np.array([-math.sin(a), math.cos(a), 0.0])
    return n, strike, np.cross(n, strike)


def plane_points(rng, k: int, dip_deg: float, azimuth_deg: float, sigma: float,
                 origin=(0.3, -0.2, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    n, e1, e2 = plane_frame(dip_deg, azimuth_deg)
    uv = rng.uniform(-SIDE / 2, SIDE / 2, size=(k, 2))
    offsets = sigma * rng.standard_normal(k)
    return np.asarray(origin) + uv[:, :1] * e1 + uv[:, 1:] * e2 + offsets[:, None] * n, n


def standard_error(sigma: float, k: int) -> float:
    return sigma / (SPREAD * math.sqrt(k))


@pytest.mark.parametrize("dip", [60.0, 0.0, 90.0, 30.0, 75.0])
@pytest.mark.parametrize("azimuth", [0.0, 37.0, 200.0])
def test_dip_of_a_noisy_plane(dip, azimuth):
    rng = np.random.default_rng(7)
    k, sigma = 2000, 0.01
    points, n = plane_points(rng, k, dip, azimuth, sigma)
    fit = fit_plane(points, cell_size=0.1)
    tolerance = math.degrees(5 * standard_error(sigma, k))         # 0.11°
    assert abs(fit.dip_deg - dip) <= tolerance
    assert math.degrees(math.acos(min(abs(float(np.dot(fit.normal, n))), 1.0))) <= tolerance
    assert fit.count == k
    assert abs(np.linalg.norm(fit.normal) - 1.0) <= EXACT
    assert fit.rms == pytest.approx(sigma, rel=0.1)                 # 2000 samples: 5 × 1/√(2k) ≈ 0.08
    assert fit.spread[2] == pytest.approx(fit.rms, rel=EXACT)
    # in-plane extents: the standard deviation of a uniform coordinate, s = L/√12. Its estimate has the
    # relative standard error ½√(0.8/k) ≈ 0.01 (uniform: var(x²) = 0.8 s⁴), and the two principal values
    # split the two equal in-plane variances (the larger first) by a few of those: 10 % is a wide margin
    assert fit.spread[0] == pytest.approx(SPREAD, rel=0.1) and fit.spread[1] == pytest.approx(SPREAD, rel=0.1)


def test_exact_plane_is_exact():
    rng = np.random.default_rng(3)
    points, n = plane_points(rng, 50, 60.0, 120.0, sigma=0.0)
    fit = fit_plane(points, cell_size=0.05)
    assert fit.dip_deg == pytest.approx(60.0, abs=1e-9)     # arccos amplifies rounding: ~1e-16/sin(60°) rad
    assert np.allclose(fit.normal, n, atol=EXACT)
    assert np.allclose(fit.centroid, points.mean(axis=0), atol=EXACT)
    assert fit.share_within == 1.0 and fit.rms <= EXACT
    h = np.array(fit.dip_direction)
    assert np.allclose(h, [math.cos(math.radians(120.0)), math.sin(math.radians(120.0)), 0.0], atol=EXACT)


def test_normal_sign_is_deterministic():
    """The fitted normal does not depend on the order or the sign conventions of the input."""
    rng = np.random.default_rng(11)
    points, _ = plane_points(rng, 300, 60.0, 10.0, sigma=0.01)
    a = fit_plane(points, 0.1)
    b = fit_plane(points[::-1], 0.1)
    c = fit_plane(points[rng.permutation(len(points))], 0.1)
    assert a.normal[2] > 0
    assert np.allclose(a.normal, b.normal, atol=1e-10) and np.allclose(a.normal, c.normal, atol=1e-10)
    vertical = fit_plane(plane_points(rng, 100, 90.0, 200.0, sigma=0.0)[0], 0.1)    # n_z = 0 to rounding
    assert abs(vertical.normal[2]) <= 1e-12 or vertical.normal[2] > 0
    if abs(vertical.normal[2]) <= 1e-12:
        assert vertical.normal[0] > 0
    assert vertical.dip_deg == pytest.approx(90.0, abs=1e-6)
    horizontal = fit_plane(plane_points(rng, 100, 0.0, 0.0, sigma=0.0)[0], 0.1)
    assert horizontal.normal == pytest.approx((0.0, 0.0, 1.0), abs=EXACT)
    assert horizontal.dip_direction == (1.0, 0.0, 0.0)


def test_share_is_one_within_the_band():
    """Offsets drawn inside ±3 h (clipped Gaussian): every point is counted."""
    rng = np.random.default_rng(5)
    h = 0.02
    points, n = plane_points(rng, 500, 60.0, 45.0, sigma=0.0)
    offsets = np.clip(rng.normal(0.0, h, len(points)), -2.5 * h, 2.5 * h)
    fit = fit_plane(points + offsets[:, None] * n, cell_size=h)
    assert fit.band == BAND_CELLS * h
    assert fit.share_within == 1.0
    assert np.all(fit.distances(points + offsets[:, None] * n) <= fit.band)


@pytest.mark.parametrize("inliers,outliers", [(120, 40), (90, 90), (150, 1)])
def test_share_with_outliers_is_the_exact_fraction(inliers, outliers):
    """Points in ± pairs about a 60° plane: inliers at 0 and ±2.5 h, outliers at ±3.5 h and ±10 h. The
    pairs keep the centroid on the plane and add only n⊗n to the scatter matrix (the cross terms cancel),
    so the fit is the construction plane exactly, and the share is inliers / all."""
    rng = np.random.default_rng(inliers + outliers)
    h = 0.01
    n, e1, e2 = plane_frame(60.0, 70.0)
    origin = np.array([0.1, 0.2, 1.0])

    def pairs(m, offsets):
        uv = rng.uniform(-SIDE / 2, SIDE / 2, size=(m, 2))
        base = origin + uv[:, :1] * e1 + uv[:, 1:] * e2
        t = np.asarray(offsets)[np.arange(m) % len(offsets)][:, None] * h * n
        return np.vstack([base + t, base - t])

    points = np.vstack([pairs(inliers, [0.0, 2.5]), pairs(outliers, [3.5, 10.0])])
    fit = fit_plane(rng.permutation(points), cell_size=h)
    assert fit.count == 2 * (inliers + outliers)
    assert fit.share_within == inliers / (inliers + outliers)
    assert np.allclose(fit.normal, n, atol=1e-9)
    assert fit.dip_deg == pytest.approx(60.0, abs=1e-6)


@pytest.mark.parametrize("points,match", [
    (np.zeros((0, 3)), "at least 3 points, got 0"),
    (np.array([[0.0, 0, 0], [1, 1, 1]]), "at least 3 points, got 2"),
    (np.array([[0.0, 0, 0], [1, 2, 3], [2, 4, 6], [-1.5, -3, -4.5]]), "collinear"),
    (np.ones((5, 3)), "collinear or coincide"),
    (np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, np.nan]]), "non-finite"),
    (np.zeros((4, 2)), r"shape \(k, 3\)"),
])
def test_degenerate_input_raises(points, match):
    with pytest.raises(ValueError, match=match):
        fit_plane(points, cell_size=0.1)


@pytest.mark.parametrize("size", [0.0, -1.0, math.inf, math.nan])
def test_bad_cell_size_raises(size):
    points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    with pytest.raises(ValueError, match="cell_size"):
        fit_plane(points, cell_size=size)


def test_fit_is_frozen_and_json_able():
    fit = fit_plane(np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0.0]]), cell_size=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        fit.dip_deg = 1.0
    assert isinstance(fit, FaultFit)
    d = fit.as_dict()
    assert d["count"] == 4 and d["dip_deg"] == 0.0 and all(isinstance(v, float) for v in d["normal"])
