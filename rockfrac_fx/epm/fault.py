"""The plane of a fault: a total-least-squares fit to crack section centroids (numpy only, no DOLFINx).

Given k points p_i (the centroids of the cut cells' section polygons) the fitted plane is the one that
minimises the sum of squared orthogonal distances Σ_i ((p_i − c)·n)² over the point c on the plane and
the unit normal n (total least squares, or orthogonal regression):

* c = (1/k) Σ_i p_i, the centroid (for any n the minimising plane passes through it);
* with X the k × 3 matrix of the centred points p_i − c and its singular value decomposition
  X = U S Vᵀ (s_1 ≥ s_2 ≥ s_3 ≥ 0), Σ_i ((p_i − c)·n)² = |X n|² is least, s_3², for n = v_3, the right
  singular vector of the smallest singular value (the eigenvector of the scatter matrix XᵀX with the
  smallest eigenvalue). v_3 is defined up to its sign; the sign is fixed so that n_z > 0, or, for a
  vertical plane (|n_z| ≤ 1e-12), n_x > 0, or, for a plane x = const too, n_y > 0.

The plane is well defined when s_2 > 0, i.e. when the points are not collinear (s_2 = 0: every plane
holding the line fits exactly); `fit_plane` refuses fewer than 3 points and points with
s_2 ≤ 1e-10 s_1 (collinear to rounding; s_1 = 0: all points coincide).

Derived quantities:

* dip δ = arccos|n_z| in degrees: the angle between the plane and the horizontal plane z = const
  (0° horizontal, 90° vertical). The load axis of the cylinder is z, so the angle between the plane and
  the load axis is 90° − δ; Mohr–Coulomb with friction angle φ predicts planes at 45° − φ/2 from the
  major principal (load) axis, i.e. δ = 45° + φ/2 (60° for φ = 30°);
* dip direction: the horizontal part (n_x, n_y, 0) of the normal, normalised ((1, 0, 0) for a horizontal
  plane): the direction of steepest descent of the plane in plan view; the vertical plane spanned by it
  and z holds the plane's dip as a line (the section a figure shows);
* distances d_i = |(p_i − c)·n| and `share_within` = #{i : d_i ≤ 3 h} / k, the fraction of points within
  a band of half-width 3 h about the plane (h: the cell size the caller gives);
* spread (s_1, s_2, s_3)/√k: the RMS extents of the points along the principal axes v_1, v_2 (in the
  plane) and v_3 = n; the last is the RMS distance to the plane. A uniform slab of thickness T has an
  RMS distance T/√12 to its mid-plane, so √12 s_3/√k is the zone's equivalent thickness.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

BAND_CELLS = 3.0            # share_within: the band's half-width in cell sizes
COLLINEAR_RTOL = 1e-10      # s_2 ≤ COLLINEAR_RTOL s_1: the points are collinear (or coincide)
VERTICAL_TOL = 1e-12        # |n_z| below this: the sign of the normal is fixed by n_x (then n_y)


@dataclasses.dataclass(frozen=True)
class FaultFit:
    """The total-least-squares plane of a point set (see the module docstring for the maths)."""

    centroid: tuple[float, float, float]      # a point of the plane: the mean of the points
    normal: tuple[float, float, float]        # unit normal, sign fixed (n_z > 0, else n_x > 0, else n_y > 0)
    dip_deg: float                            # arccos|n_z| [°]: 0 horizontal, 90 vertical
    dip_direction: tuple[float, float, float]  # unit horizontal direction of the normal's horizontal part
    share_within: float                       # fraction of points at distance ≤ band from the plane
    band: float                               # BAND_CELLS × cell_size
    count: int                                # number of points
    rms: float                                # RMS distance of the points to the plane (= spread[2])
    spread: tuple[float, float, float]        # RMS extents along the principal axes, largest first

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Orthogonal distances |(p − c)·n| of `points` (k, 3) to the plane."""
        return np.abs((np.asarray(points, dtype=float) - self.centroid) @ np.asarray(self.normal))

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _oriented(n: np.ndarray) -> np.ndarray:
    for axis in (2, 0, 1):
        if abs(n[axis]) > VERTICAL_TOL:
            return n if n[axis] > 0 else -n
    return n


def fit_plane(points, cell_size: float) -> FaultFit:
    """The total-least-squares plane of `points` (k, 3) and the share of them within 3 × `cell_size`.

    Raises ValueError for fewer than 3 points, non-finite coordinates, collinear or coincident points,
    or a cell size that is not a positive finite number."""
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"fit_plane: points must be an array of shape (k, 3), got shape {p.shape}")
    if len(p) < 3:
        raise ValueError(f"fit_plane: a plane needs at least 3 points, got {len(p)}")
    if not np.all(np.isfinite(p)):
        raise ValueError("fit_plane: points hold non-finite coordinates")
    if not (math.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"fit_plane: cell_size must be a positive finite number, got {cell_size}")
    c = p.mean(axis=0)
    x = p - c
    _, s, vt = np.linalg.svd(x, full_matrices=False)
    if s[1] <= COLLINEAR_RTOL * s[0] or s[0] == 0.0:
        raise ValueError(f"fit_plane: the {len(p)} points are collinear or coincide (singular values "
                         f"{s[0]:.3g}, {s[1]:.3g}, {s[2]:.3g}): no unique plane")
    n = _oriented(vt[2] / np.linalg.norm(vt[2]))
    dip = math.degrees(math.acos(min(abs(float(n[2])), 1.0)))
    horizontal = np.array([n[0], n[1], 0.0])
    length = np.linalg.norm(horizontal)
    direction = horizontal / length if length > VERTICAL_TOL else np.array([1.0, 0.0, 0.0])
    band = BAND_CELLS * float(cell_size)
    d = np.abs(x @ n)
    return FaultFit(centroid=tuple(map(float, c)), normal=tuple(map(float, n)), dip_deg=dip,
                    dip_direction=tuple(map(float, direction)),
                    share_within=float(np.count_nonzero(d <= band)) / len(p), band=band, count=len(p),
                    rms=float(np.sqrt(np.mean(d**2))), spread=tuple(float(v) for v in s / math.sqrt(len(p))))
