"""Planar pre-existing flaws (rectangles, ellipses, discs) at any position and orientation.

Pure numpy (no DOLFINx), so the geometry is testable on the host. Bad arguments raise
`rockfrac_fx.validate.ParameterError` (a ValueError): command lines report them as one line, exit 2.

A flaw is a planar region of the plane through ``center`` with unit ``normal``. Its in-plane frame is
(``axis``, ``axis2`` = normal × axis), so (axis, axis2, normal) is right-handed; ``half_lengths`` = (a, b)
are the half sizes along axis and axis2 (a rectangle of 2a × 2b, an ellipse of semi-axes a, b, a disc of
radius r = a = b). ``normal`` orients the flaw: the element partition puts the nodes on its + side into
group B (see :mod:`rockfrac_fx.epm.partition`).

Orientation helpers use z up: :func:`inclined_normal` is the upward unit normal of a plane dipping by
``dip_deg`` from horizontal towards the horizontal direction at ``dip_direction_deg`` measured from +x
counter-clockwise about +z (a mathematical angle, not a geological azimuth from north).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rockfrac_fx.validate import ParameterError

__all__ = [
    "SHAPES",
    "Flaw",
    "dip_vector",
    "disc",
    "ellipse",
    "inclined_normal",
    "rectangle",
    "strike_vector",
]

SHAPES = ("rectangle", "ellipse", "disc")


def _vec3(value, name: str) -> np.ndarray:
    v = np.array(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} must be a finite 3-vector, got {value!r}")
    return v


def _positive(value, name: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a finite number > 0, got {value!r}") from None
    if not (np.isfinite(x) and x > 0.0):
        raise ParameterError(f"{name} must be a finite number > 0, got {value!r}")
    return x


def _frozen(v: np.ndarray) -> np.ndarray:
    v.setflags(write=False)
    return v


@dataclass(frozen=True, eq=False)
class Flaw:
    """A planar flaw. Equality is identity (numpy fields); the arrays are read-only.

    ``normal`` is normalised (a zero normal is rejected); ``axis`` is projected onto the flaw plane
    and normalised (an axis parallel to the normal is rejected). A disc needs half_lengths (r, r).
    """

    shape: str
    center: np.ndarray
    normal: np.ndarray
    axis: np.ndarray
    half_lengths: tuple[float, float]
    pressurised: bool = False
    name: str = ""

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ParameterError(f"shape must be one of {SHAPES}, got {self.shape!r}")
        center = _vec3(self.center, "center")
        normal = _vec3(self.normal, "normal")
        nn = float(np.linalg.norm(normal))
        if not nn > 0.0:
            raise ParameterError("normal must be a nonzero 3-vector, got (0, 0, 0)")
        normal = normal / nn
        axis = _vec3(self.axis, "axis")
        na0 = float(np.linalg.norm(axis))
        axis = axis - (axis @ normal) * normal
        na = float(np.linalg.norm(axis))
        if not (na0 > 0.0 and na > 1e-9 * na0):
            raise ParameterError(
                f"axis must be a nonzero 3-vector not parallel to the normal, got {self.axis!r}")
        axis = axis / na
        try:
            hl = tuple(self.half_lengths)
        except TypeError:
            hl = ()
        if len(hl) != 2:
            raise ParameterError(f"half_lengths must be two numbers (a, b) > 0, got {self.half_lengths!r}")
        a = _positive(hl[0], "half_lengths[0] (a)")
        b = _positive(hl[1], "half_lengths[1] (b)")
        if self.shape == "disc" and not np.isclose(a, b, rtol=1e-12, atol=0.0):
            raise ParameterError(
                f"a disc needs half_lengths (r, r), equal entries; got {self.half_lengths!r}")
        object.__setattr__(self, "center", _frozen(center))
        object.__setattr__(self, "normal", _frozen(normal))
        object.__setattr__(self, "axis", _frozen(axis))
        object.__setattr__(self, "half_lengths", (a, a if self.shape == "disc" else b))
        object.__setattr__(self, "pressurised", bool(self.pressurised))
        object.__setattr__(self, "name", str(self.name))

    @property
    def axis2(self) -> np.ndarray:
        """Second in-plane axis, normal × axis."""
        return np.cross(self.normal, self.axis)

    @property
    def area(self) -> float:
        a, b = self.half_lengths
        return 4.0 * a * b if self.shape == "rectangle" else float(np.pi * a * b)

    @property
    def bounding_radius(self) -> float:
        """Radius of the smallest circle about ``center`` (in the plane) containing the flaw."""
        a, b = self.half_lengths
        return float(np.hypot(a, b)) if self.shape == "rectangle" else max(a, b)

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (…, 3) → (…) of points from the flaw plane, positive on the +normal side."""
        return (np.asarray(points, dtype=float) - self.center) @ self.normal

    def in_plane_coords(self, points: np.ndarray) -> np.ndarray:
        """Coordinates (…, 3) → (…, 2) of the points' projections in the frame (axis, axis2)."""
        d = np.asarray(points, dtype=float) - self.center
        return np.stack([d @ self.axis, d @ self.axis2], axis=-1)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Whether each point's projection onto the plane lies inside the flaw (boundary included)."""
        uv = self.in_plane_coords(points)
        a, b = self.half_lengths
        if self.shape == "rectangle":
            return (np.abs(uv[..., 0]) <= a) & (np.abs(uv[..., 1]) <= b)
        return (uv[..., 0] / a) ** 2 + (uv[..., 1] / b) ** 2 <= 1.0


def rectangle(center, normal, axis, a: float, b: float, **kw) -> Flaw:
    """Rectangle of 2a (along ``axis``) × 2b (along normal × axis)."""
    return Flaw("rectangle", center, normal, axis, (_positive(a, "a"), _positive(b, "b")), **kw)


def ellipse(center, normal, axis, a: float, b: float, **kw) -> Flaw:
    """Ellipse with semi-axis a along ``axis`` and b along normal × axis."""
    return Flaw("ellipse", center, normal, axis, (_positive(a, "a"), _positive(b, "b")), **kw)


def disc(center, normal, radius: float, axis=None, **kw) -> Flaw:
    """Disc (penny) of the given radius; ``axis`` (default: any in-plane direction) only fixes the frame."""
    r = _positive(radius, "radius")
    if axis is None:
        n = _vec3(normal, "normal")
        axis = np.eye(3)[int(np.argmin(np.abs(n)))]
    return Flaw("disc", center, normal, axis, (r, r), **kw)


def _angles(dip_deg: float, dip_direction_deg: float) -> tuple[float, float]:
    dip, ddir = float(dip_deg), float(dip_direction_deg)
    if not (np.isfinite(dip) and 0.0 <= dip <= 90.0):
        raise ParameterError(f"dip_deg must be in [0, 90] degrees, got {dip_deg!r}")
    if not np.isfinite(ddir):
        raise ParameterError(
            f"dip_direction_deg must be a finite angle in degrees, got {dip_direction_deg!r}")
    return np.radians(dip), np.radians(ddir)


def inclined_normal(dip_deg: float, dip_direction_deg: float = 0.0) -> np.ndarray:
    """Upward unit normal of a plane dipping ``dip_deg`` from horizontal (z up).

    The plane descends towards the horizontal direction (cos φ, sin φ, 0), φ = ``dip_direction_deg`` from
    +x counter-clockwise about +z: n = (sin δ cos φ, sin δ sin φ, cos δ). dip 0 → (0, 0, 1); dip 90 → a
    vertical plane with horizontal normal (cos φ, sin φ, 0).
    """
    d, p = _angles(dip_deg, dip_direction_deg)
    return np.array([np.sin(d) * np.cos(p), np.sin(d) * np.sin(p), np.cos(d)])


def dip_vector(dip_deg: float, dip_direction_deg: float = 0.0) -> np.ndarray:
    """Unit down-dip vector lying in the plane of :func:`inclined_normal` (a natural rectangle ``axis``)."""
    d, p = _angles(dip_deg, dip_direction_deg)
    return np.array([np.cos(d) * np.cos(p), np.cos(d) * np.sin(p), -np.sin(d)])


def strike_vector(dip_deg: float, dip_direction_deg: float = 0.0) -> np.ndarray:
    """Unit horizontal vector in the plane of :func:`inclined_normal`: normal × dip_vector."""
    _, p = _angles(dip_deg, dip_direction_deg)
    return np.array([-np.sin(p), np.cos(p), 0.0])
