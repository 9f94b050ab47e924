"""Structured box meshes with each hexahedron split into 5 tetrahedra (the paper's meshes).

DOLFINx's `create_box` splits a hexahedron into 6 tetrahedra; the paper's cell counts
(12×24×34 nodes → 41,745 tets, 26³ → 78,125, 32³ → 148,955, 30×44×30 → 180,815) follow from a 5-tet
split: one central tetrahedron on four alternate corners of the hexahedron plus four corner tetrahedra.

Conformity: the central tetrahedron always uses the four corners whose *global* node parity i+j+k is
even (so the split orientation alternates in a checkerboard). Every face diagonal of every hexahedron
then joins two even nodes, so two neighbouring hexahedra cut their shared face along the same diagonal.

Node numbering: node (i, j, k) has index i + nx·(j + ny·k) (x fastest).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from mpi4py import MPI

if TYPE_CHECKING:
    from dolfinx.mesh import Mesh

__all__ = ["box_cell_count", "box_mesh", "box_points_cells", "grid_spacing", "mid_layer", "signed_volumes"]

# Local corner (a, b, c) ∈ {0,1}³ of a hexahedron has local index a + 2b + 4c.
_CORNERS = np.array([(a, b, c) for c in (0, 1) for b in (0, 1) for a in (0, 1)], dtype=np.int64)


def _five_tet_template(central_parity: int) -> np.ndarray:
    """(5, 4) local corner indices: central tet on corners with a+b+c ≡ central_parity (mod 2), first."""
    parity = _CORNERS.sum(axis=1) % 2
    central = np.flatnonzero(parity == central_parity)
    tets = [central]
    for corner in np.flatnonzero(parity != central_parity):
        # The three corners sharing an edge with `corner` all belong to the central tetrahedron.
        nbrs = np.flatnonzero(np.abs(_CORNERS - _CORNERS[corner]).sum(axis=1) == 1)
        tets.append(np.concatenate(([corner], nbrs)))
    return np.array(tets, dtype=np.int64)


_TEMPLATES = (_five_tet_template(0), _five_tet_template(1))


def _as_triple(values: Sequence[float] | float, name: str, kind: type) -> tuple:
    vals = tuple(kind(v) for v in values) if np.ndim(values) else (kind(values),) * 3
    if len(vals) != 3:
        raise ValueError(f"{name} must have 3 entries, got {values!r}")
    return vals


def grid_spacing(lengths: Sequence[float], nodes: Sequence[int]) -> tuple[float, float, float]:
    """Node spacing (hx, hy, hz) = L/(n−1) of the structured grid: the element size knob of the box cases."""
    L = _as_triple(lengths, "lengths", float)
    n = _as_triple(nodes, "nodes", int)
    return tuple(Li / (ni - 1) for Li, ni in zip(L, n, strict=True))


def mid_layer(coordinate: float, spacing: float) -> float:
    """The mid-layer plane (half-way between two node planes, origin 0) nearest to `coordinate`: where
    a flaw plane cuts the cells of one layer cleanly instead of touching nodes. Symmetric: for a box of
    length (n−1)·spacing, mid_layer(L − x) = L − mid_layer(x) (but at exact ties)."""
    return (round(coordinate / spacing - 0.5) + 0.5) * spacing


def box_cell_count(nodes: Sequence[int]) -> int:
    """Number of tetrahedra of the 5-tet split: (nx−1)(ny−1)(nz−1)·5."""
    nx, ny, nz = _as_triple(nodes, "nodes", int)
    return (nx - 1) * (ny - 1) * (nz - 1) * 5


def box_points_cells(
    lengths: Sequence[float] = (1.0, 1.0, 1.0),
    nodes: Sequence[int] = (2, 2, 2),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) float64 and cells (M, 4) int64 of a box of nx×ny×nz nodes, 5 tets per hexahedron.

    Every tetrahedron is positively oriented (det[x1−x0, x2−x0, x3−x0] > 0), N = nx·ny·nz,
    M = (nx−1)(ny−1)(nz−1)·5. Fully vectorised: the paper's largest grid (30×44×30) takes milliseconds.
    """
    L = _as_triple(lengths, "lengths", float)
    n = _as_triple(nodes, "nodes", int)
    x0 = _as_triple(origin, "origin", float)
    if min(n) < 2:
        raise ValueError(f"need at least 2 nodes per direction, got nodes={n}")
    if min(L) <= 0.0:
        raise ValueError(f"lengths must be positive, got {L}")
    nx, ny, nz = n

    axes = [x0[d] + np.linspace(0.0, L[d], n[d]) for d in range(3)]
    # indexing="ij" then Fortran-order ravel gives x fastest: index i + nx*(j + ny*k).
    grid = np.meshgrid(*axes, indexing="ij")
    points = np.column_stack([g.ravel(order="F") for g in grid]).astype(np.float64, copy=False)

    i, j, k = (np.arange(m - 1, dtype=np.int64) for m in n)
    hi, hj, hk = (a.ravel(order="F") for a in np.meshgrid(i, j, k, indexing="ij"))
    base = hi + nx * (hj + ny * hk)  # global index of corner (0,0,0) of each hexahedron
    corner_offset = _CORNERS[:, 0] + nx * (_CORNERS[:, 1] + ny * _CORNERS[:, 2])  # (8,)

    # Local corner parity that is globally even: equal to the hexahedron's parity (i+j+k) mod 2.
    hex_parity = (hi + hj + hk) % 2
    local = np.where(hex_parity[:, None, None] == 0, _TEMPLATES[0][None], _TEMPLATES[1][None])
    cells = (base[:, None, None] + corner_offset[local]).reshape(-1, 4)

    # Orient: swap the last two vertices wherever the signed volume is negative.
    neg = signed_volumes(points, cells) < 0.0
    cells[neg, 2], cells[neg, 3] = cells[neg, 3].copy(), cells[neg, 2].copy()
    return points, cells


def signed_volumes(points: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """Signed volume det[x1−x0, x2−x0, x3−x0]/6 of each tetrahedron (positive = right-handed)."""
    x = points[cells]
    e = x[:, 1:, :] - x[:, :1, :]
    return np.linalg.det(e) / 6.0


def box_mesh(
    comm: MPI.Comm,
    lengths: Sequence[float] = (1.0, 1.0, 1.0),
    nodes: Sequence[int] = (2, 2, 2),
    origin: Sequence[float] = (0.0, 0.0, 0.0),
) -> Mesh:
    """Distributed DOLFINx mesh (P1 tetrahedra) of `box_points_cells`, built on rank 0 and partitioned.

    Cell i of the returned mesh has `original_cell_index` i of `box_points_cells`, whatever the number
    of ranks (that is what rank-independent heterogeneity fields key on).
    """
    from rockfrac_fx import compat

    if comm.rank == 0:
        points, cells = box_points_cells(lengths, nodes, origin)
    else:
        points, cells = np.empty((0, 3), dtype=np.float64), np.empty((0, 4), dtype=np.int64)
    return compat.create_mesh(comm, cells, points)
