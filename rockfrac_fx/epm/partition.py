"""Element partition method: cut tetrahedra by planes (pure numpy, vectorised over cells).

A plane (point p, unit normal n) splits the four nodes of a tetrahedron into group A (− side) and
group B (+ side): Type I (1|3, triangular section) or Type II (2|2, quadrilateral section). For each cut
cell this module gives the groups, the section polygon (the crack surface), its area A_c and the gap
vector d = x̄_B − x̄_A, so that for a P1 field u the displacement jump across the crack is w = ∇u·d.

Nodes on the plane
------------------
The signed distance of node x is s = (x − p)·n. A node with |s| <= tol·L (tol = 1e-10; L = the
``length_scale`` argument, by default the largest edge length of the tetrahedra in the call, one scale
for all of them so a node shared by several cells is classified alike in each) is treated as lying on
the plane: its s is set to exactly 0 and it is assigned to group B (the + side). (In parallel, pass
the same ``length_scale`` on every rank, e.g. the global mesh size, so the classification does not
depend on the partitioning.) Then:

* a tetrahedron is cut when both groups are non-empty, i.e. at least one node is strictly on the − side
  and at least one node is on the plane or on the + side;
* the section vertices are the intersections of the plane with the edges joining an A node to a B node
  (an edge ending on an on-plane node gives that node itself);
* cut candidates whose section has no area (area <= (tol·h)², h the cell's longest edge) are skipped:
  a cell touching the plane from the − side at one node or along one edge is *not* cut (its section
  degenerates to that node or edge exactly, area 0).

Consequences, for a plane that passes through mesh nodes:

* a cell whose face lies in the plane is cut only if its fourth node is on the − side (Type I, the
  section is that face); the neighbour across the face (fourth node on the + side) is all-B and not cut.
  So a flaw lying on a mesh face plane cuts exactly the one layer of cells on its − side that own a face
  in the plane, and every point of the plane is covered by exactly one section;
* a cell straddling the plane (nodes strictly on both sides) is always cut and its section is the exact
  plane ∩ tetrahedron polygon. If one on-plane node joins a 2|2 split (one on-plane, one +, two −), the
  grouping stays Type II (kind 2, what the contact element couples) while the section is a triangle
  (two edges end at the same node): its polygon has 3 vertices and a NaN 4th row. ``kind`` describes the
  node groups, ``n_vertices`` the section polygon; they differ only in this case.

Summed over a conforming mesh the section areas equal the area of the plane's cross-section of the
meshed domain exactly (up to rounding), whether or not the plane passes through nodes.

Polygons are ordered cyclically and counter-clockwise seen from the + side, i.e. the polygon's
right-hand normal is +n; they are convex and never self-intersecting.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .flaws import Flaw

__all__ = ["Partition", "cells_cut_by_plane", "cut_tetrahedra", "flaw_cut", "merge"]

DEFAULT_TOL = 1e-10

_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])


def _edge_tables() -> tuple[np.ndarray, np.ndarray]:
    """For each side pattern (bit i set = node i in B), the 4 (A node, B node) edges of the section.

    Type I: the three edges from the lone node, the third repeated. Type II (A = a1 a2, B = b1 b2):
    a1b1, a1b2, a2b2, a2b1 — consecutive edges share a face, so the quadrilateral is convex and cyclic.
    """
    ea = np.zeros((16, 4), dtype=np.intp)
    eb = np.zeros((16, 4), dtype=np.intp)
    for code in range(1, 15):
        b = [i for i in range(4) if code >> i & 1]
        a = [i for i in range(4) if not code >> i & 1]
        if len(b) == 2:
            pairs = [(a[0], b[0]), (a[0], b[1]), (a[1], b[1]), (a[1], b[0])]
        elif len(b) == 1:
            pairs = [(i, b[0]) for i in a]
        else:
            pairs = [(a[0], j) for j in b]
        pairs += pairs[-1:] * (4 - len(pairs))
        ea[code], eb[code] = np.array(pairs).T
    return ea, eb


_EA, _EB = _edge_tables()


@dataclass
class Partition:
    """Cut cells (arrays of length k, one entry per cut cell)."""

    cells: np.ndarray  # (k,) local cell indices
    normal: np.ndarray  # (k, 3) unit normal of the crack plane; group B is on its + side
    side_b: np.ndarray  # (k, 4) bool: node on the + side (group B)
    kind: np.ndarray  # (k,) 1 = Type I (1|3), 2 = Type II (2|2)
    polygon: np.ndarray  # (k, 4, 3) section vertices, cyclic, counter-clockwise about +normal; NaN 4th row
    area: np.ndarray  # (k,) section area
    gap_vector: np.ndarray  # (k, 3) mean(x of B nodes) − mean(x of A nodes)

    def __post_init__(self) -> None:
        k = len(self.cells)
        shapes = {
            "normal": (k, 3),
            "side_b": (k, 4),
            "kind": (k,),
            "polygon": (k, 4, 3),
            "area": (k,),
            "gap_vector": (k, 3),
        }
        for name, shape in shapes.items():
            got = np.shape(getattr(self, name))
            if got != shape:
                raise ValueError(f"Partition.{name} must have shape {shape}, got {got}")

    def __len__(self) -> int:
        return len(self.cells)

    @classmethod
    def empty(cls) -> Partition:
        return cls(
            cells=np.zeros(0, dtype=np.int64),
            normal=np.zeros((0, 3)),
            side_b=np.zeros((0, 4), dtype=bool),
            kind=np.zeros(0, dtype=np.int8),
            polygon=np.zeros((0, 4, 3)),
            area=np.zeros(0),
            gap_vector=np.zeros((0, 3)),
        )

    def select(self, mask: np.ndarray) -> Partition:
        """Subset by a boolean mask of length k or by an index array (copies)."""
        m = np.asarray(mask)
        if m.dtype == bool and m.shape != (len(self),):
            raise ValueError(f"mask must have shape ({len(self)},), got {m.shape}")
        return Partition(
            cells=self.cells[m],
            normal=self.normal[m],
            side_b=self.side_b[m],
            kind=self.kind[m],
            polygon=self.polygon[m],
            area=self.area[m],
            gap_vector=self.gap_vector[m],
        )

    @property
    def n_vertices(self) -> np.ndarray:
        """(k,) number of section vertices: 3 (triangle, NaN 4th row) or 4."""
        return np.where(np.isnan(self.polygon[:, 3, 0]), 3, 4)

    @property
    def centroid(self) -> np.ndarray:
        """(k, 3) area centroid of each section polygon."""
        return _polygon_centroid(self.polygon, self.normal)


def _polygon_centroid(polygon: np.ndarray, normal: np.ndarray) -> np.ndarray:
    p = np.where(np.isnan(polygon[:, 3:4]), polygon[:, 2:3], polygon[:, 3:4])
    p = np.concatenate([polygon[:, :3], p], axis=1)
    v0 = p[:, 0]
    # fan (v0, v1, v2), (v0, v2, v3); a triangle's second fan triangle is degenerate (zero weight)
    w1 = np.einsum("ij,ij->i", np.cross(p[:, 1] - v0, p[:, 2] - v0), normal)
    w2 = np.einsum("ij,ij->i", np.cross(p[:, 2] - v0, p[:, 3] - v0), normal)
    c1 = (v0 + p[:, 1] + p[:, 2]) / 3.0
    c2 = (v0 + p[:, 2] + p[:, 3]) / 3.0
    w = w1 + w2
    safe = np.where(w != 0.0, w, 1.0)[:, None]
    c = (w1[:, None] * c1 + w2[:, None] * c2) / safe
    return np.where((w != 0.0)[:, None], c, p.mean(axis=1))


def _prepare(vertices, point, normal) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=float)
    if v.ndim != 3 or v.shape[1:] != (4, 3):
        raise ValueError(f"vertices must have shape (k, 4, 3), got {v.shape}")
    k = v.shape[0]
    p = np.asarray(point, dtype=float)
    n = np.asarray(normal, dtype=float)
    for name, arr in (("point", p), ("normal", n)):
        if arr.shape not in ((3,), (k, 3)):
            raise ValueError(f"{name} must have shape (3,) or ({k}, 3), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite")
    nn = np.linalg.norm(n, axis=-1, keepdims=True)
    if np.any(nn == 0.0):
        raise ValueError("normal must be nonzero (each row a nonzero 3-vector)")
    n = np.broadcast_to(n / nn, (k, 3))
    p = np.broadcast_to(p, (k, 3))
    return v, p, n


def _cut(v: np.ndarray, p: np.ndarray, n: np.ndarray, tol: float, length_scale: float | None):
    """Mask (k,) of cut cells and the Partition of those cells (``cells`` = positions in v)."""
    k = v.shape[0]
    if k == 0:
        return np.zeros(0, dtype=bool), Partition.empty()
    if not (np.isfinite(tol) and tol >= 0.0):
        raise ValueError(f"tol must be a finite number >= 0, got {tol!r}")
    e = v[:, _EDGES[:, 1]] - v[:, _EDGES[:, 0]]
    h = np.sqrt(np.max(np.einsum("kej,kej->ke", e, e), axis=1))
    scale = float(np.max(h)) if length_scale is None else float(length_scale)
    if not (np.isfinite(scale) and scale >= 0.0):
        raise ValueError(f"length_scale must be a finite number >= 0, got {length_scale!r}")

    s = np.einsum("kij,kj->ki", v - p[:, None, :], n)
    s[np.abs(s) <= tol * scale] = 0.0  # on the plane: exactly 0, group B
    side_b = s >= 0.0
    nb = side_b.sum(axis=1)
    cand = np.flatnonzero((nb > 0) & (nb < 4))

    code = side_b[cand].astype(np.intp) @ (1 << np.arange(4))
    ia, ib = _EA[code], _EB[code]
    vc, sc = v[cand], s[cand]
    xa = np.take_along_axis(vc, ia[:, :, None], axis=1)
    xb = np.take_along_axis(vc, ib[:, :, None], axis=1)
    sa = np.take_along_axis(sc, ia, axis=1)[:, :, None]  # < 0 strictly
    sb = np.take_along_axis(sc, ib, axis=1)[:, :, None]  # >= 0
    x = np.where(sb == 0.0, xb, (sb * xa - sa * xb) / (sb - sa))

    nc = n[cand]
    avec = 0.5 * np.cross(x[:, 2] - x[:, 0], x[:, 3] - x[:, 1])  # area vector of the (degenerate) quad
    area = np.linalg.norm(avec, axis=1)
    keep = area > (tol * h[cand]) ** 2
    cand, x, area, nc = cand[keep], x[keep], area[keep], nc[keep]
    flip = np.einsum("ij,ij->i", avec[keep], nc) < 0.0
    x[flip] = x[flip][:, [0, 3, 2, 1]]

    # A repeated vertex (Type I's 4th, or a 2|2 split with one node on the plane) goes to the end as NaN.
    dup = np.all(x == np.roll(x, 1, axis=1), axis=2)
    has = dup.any(axis=1)
    first = np.argmax(dup, axis=1)
    key = np.arange(4) + 4 * (has[:, None] & (np.arange(4) == first[:, None]))
    x = np.take_along_axis(x, np.argsort(key, axis=1, kind="stable")[:, :, None], axis=1)
    x[has, 3] = np.nan

    sbc = side_b[cand]
    nbc = nb[cand][:, None]
    wb = sbc[:, :, None].astype(float)
    vk = v[cand]
    gap = (wb * vk).sum(axis=1) / nbc - ((1.0 - wb) * vk).sum(axis=1) / (4 - nbc)

    mask = np.zeros(k, dtype=bool)
    mask[cand] = True
    part = Partition(
        cells=cand.astype(np.int64),
        normal=np.ascontiguousarray(nc),
        side_b=sbc,
        kind=np.where(nb[cand] == 2, 2, 1).astype(np.int8),
        polygon=x,
        area=area,
        gap_vector=gap,
    )
    return mask, part


def cut_tetrahedra(
    vertices: np.ndarray,
    point: np.ndarray,
    normal: np.ndarray,
    cells: np.ndarray | None = None,
    *,
    tol: float = DEFAULT_TOL,
    length_scale: float | None = None,
) -> Partition:
    """Cut every given tetrahedron by its plane; return the cells actually cut.

    vertices (k, 4, 3); point and normal (3,) (one plane) or (k, 3) (a plane per cell; normals need not
    be unit). ``cells`` (k,) labels the tetrahedra (default 0..k−1); the result holds the labels of the
    cut ones. Nodes within tol·length_scale of the plane go to group B (module docstring).
    """
    v, p, n = _prepare(vertices, point, normal)
    _, part = _cut(v, p, n, tol, length_scale)
    if cells is not None:
        labels = np.asarray(cells)
        if labels.shape != (v.shape[0],):
            raise ValueError(f"cells must have shape ({v.shape[0]},), got {labels.shape}")
        part.cells = labels[part.cells]
    return part


def cells_cut_by_plane(
    vertices: np.ndarray,
    point: np.ndarray,
    normal: np.ndarray,
    *,
    tol: float = DEFAULT_TOL,
    length_scale: float | None = None,
) -> np.ndarray:
    """Bool mask (k,) of the tetrahedra with nodes in both groups and a section of positive area.

    Exactly the cells :func:`cut_tetrahedra` returns (same node-on-plane rule).
    """
    v, p, n = _prepare(vertices, point, normal)
    return _cut(v, p, n, tol, length_scale)[0]


def flaw_cut(
    vertices: np.ndarray,
    flaw: Flaw,
    *,
    tol: float = DEFAULT_TOL,
    length_scale: float | None = None,
) -> Partition:
    """Cells (indices into ``vertices``) the flaw cuts.

    A cell is cut when the flaw's plane cuts it (see :func:`cut_tetrahedra`) and the area centroid of its
    section polygon projects inside the flaw shape (boundary included).
    """
    part = cut_tetrahedra(vertices, flaw.center, flaw.normal, tol=tol, length_scale=length_scale)
    return part.select(flaw.contains(part.centroid))


def merge(a: Partition, b: Partition, *more: Partition) -> Partition:
    """Union of partitions, sorted by cell index; a cell in several keeps the first one's entry.

    One crack plane per cell: a cell that ``a`` already cuts is not cut again by ``b``.
    """
    parts = (a, b, *more)
    cat = Partition(
        cells=np.concatenate([q.cells for q in parts]),
        normal=np.concatenate([q.normal for q in parts]),
        side_b=np.concatenate([q.side_b for q in parts]),
        kind=np.concatenate([q.kind for q in parts]),
        polygon=np.concatenate([q.polygon for q in parts]),
        area=np.concatenate([q.area for q in parts]),
        gap_vector=np.concatenate([q.gap_vector for q in parts]),
    )
    _, first = np.unique(cat.cells, return_index=True)
    return cat.select(first)
