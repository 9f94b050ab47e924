"""Geometry of the element partition method (rockfrac_fx.epm.flaws / .partition): numpy only, host-testable.

Tolerances: coordinates are O(1) and every quantity is a handful of float64 operations from them, so
rounding errors are ~1e-16 per value and ~1e-14 for sums over a few thousand cells; 1e-12 is used for
"exact" results (a margin of ~100× over accumulated rounding that still catches any real mistake, whose
size would be O(h²) ≥ 1e-3 here). Discretisation errors (a curved flaw edge resolved by a staircase of
cells) are tested against their own, much larger, bounds with the reason given at the test.
"""

from __future__ import annotations

import dataclasses
import itertools
import time

import numpy as np
import pytest

from rockfrac_fx.epm import flaws
from rockfrac_fx.epm.flaws import Flaw, dip_vector, disc, ellipse, inclined_normal, rectangle, strike_vector
from rockfrac_fx.epm.partition import (
    Partition,
    cells_cut_by_plane,
    cut_tetrahedra,
    flaw_cut,
    merge,
)

EXACT = 1e-12
EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
UNIT_TET = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]])


# ---------------------------------------------------------------------------------------------------------
# small structured box meshes, built here so the test needs only numpy


def box_mesh(n, lengths=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0), split=6):
    """Points (N, 3) and cells (M, 4) of a box of n = (nx, ny, nz) hexahedra, 5 or 6 tets per hexahedron.

    split=6: Kuhn split (every tet holds the hexahedron's main diagonal); split=5: a central tet on the
    corners of even global parity plus four corner tets (the paper's meshes). Both are conforming.
    """
    nx, ny, nz = n
    ax = [np.linspace(o, o + L, m + 1) for o, L, m in zip(origin, lengths, n, strict=True)]
    X, Y, Z = np.meshgrid(*ax, indexing="ij")
    points = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
    idx = np.arange(points.shape[0]).reshape(nx + 1, ny + 1, nz + 1)
    corners = np.array(list(itertools.product((0, 1), repeat=3)))  # local corner (a, b, c)
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    ii, jj, kk = ii.ravel(), jj.ravel(), kk.ravel()
    hexes = idx[ii[:, None] + corners[:, 0], jj[:, None] + corners[:, 1], kk[:, None] + corners[:, 2]]
    loc = {tuple(c): i for i, c in enumerate(corners)}
    if split == 6:
        tets = []
        for perm in itertools.permutations(range(3)):
            c, path = np.zeros(3, dtype=int), [loc[(0, 0, 0)]]
            for d in perm:
                c[d] = 1
                path.append(loc[tuple(c)])
            tets.append(path)
        cells = hexes[:, np.array(tets)].reshape(-1, 4)
    else:
        templates = []
        for parity in (0, 1):
            central = [i for i, c in enumerate(corners) if c.sum() % 2 == parity]
            t = [central]
            for i, c in enumerate(corners):
                if c.sum() % 2 != parity:
                    t.append([i] + [j for j, d in enumerate(corners) if np.abs(d - c).sum() == 1])
            templates.append(np.array(t))
        par = (ii + jj + kk) % 2
        cells = np.where(par[:, None, None] == 0, hexes[:, templates[0]], hexes[:, templates[1]]).reshape(
            -1, 4
        )
    return points, cells


def signed_volumes(vertices):
    e = vertices[:, 1:] - vertices[:, :1]
    return np.linalg.det(e) / 6.0


def box_section_area(lo, hi, point, normal):
    """Area of plane ∩ box, computed independently of any mesh: the plane's crossings of the 12 box
    edges (and box corners on it), ordered by angle in the plane, shoelace formula."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    n = np.asarray(normal, float) / np.linalg.norm(normal)
    corners = np.array(
        [[(lo, hi)[b][d] for d, b in enumerate(bits)] for bits in itertools.product((0, 1), repeat=3)]
    )
    s = (corners - point) @ n
    pts = list(corners[s == 0.0])
    for i, j in itertools.combinations(range(8), 2):
        if np.count_nonzero(corners[i] != corners[j]) == 1 and s[i] * s[j] < 0.0:
            pts.append(corners[i] + s[i] / (s[i] - s[j]) * (corners[j] - corners[i]))
    pts = np.unique(np.round(np.array(pts), 14), axis=0)
    u = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    w = np.cross(n, u)
    q = np.stack([(pts - pts.mean(0)) @ u, (pts - pts.mean(0)) @ w], 1)
    q = q[np.argsort(np.arctan2(q[:, 1], q[:, 0]))]
    return 0.5 * abs(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - q[:, 1] * np.roll(q[:, 0], -1)))


def edge_crossings(vertices, side_b, point, normal):
    """(k, 6, 3) crossing of the plane with each A–B edge (NaN for edges within one group)."""
    s = np.einsum("kij,kj->ki", vertices - point, normal)
    i, j = EDGES[:, 0], EDGES[:, 1]
    si, sj = s[:, i, None], s[:, j, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = vertices[:, i] + si / (si - sj) * (vertices[:, j] - vertices[:, i])
    return np.where((side_b[:, i] != side_b[:, j])[:, :, None], x, np.nan)


def check_polygons(part: Partition, vertices, point, normal, scale=1.0):
    """Properties every section polygon must have (generic planes: no node on the plane)."""
    point = np.broadcast_to(np.asarray(point, float), (len(part), 3))[:, None, :]
    normal = np.broadcast_to(np.asarray(normal, float), (len(part), 3))
    P = part.polygon
    nv = part.n_vertices
    tri = nv == 3
    # 4th row NaN exactly for triangles; Type I sections are triangles
    assert np.all(np.isnan(P[tri, 3])) and not np.any(np.isnan(P[~tri]))
    assert np.all(tri[part.kind == 1])
    # vertices on the plane: |s| is rounding of O(1) coordinates
    s = np.einsum("kij,kj->ki", P - point, part.normal)
    assert np.nanmax(np.abs(s), initial=0.0) <= EXACT * scale
    # vertex set == set of A–B edge crossings (each vertex on an A–B edge and each such edge used once)
    X = edge_crossings(vertices, part.side_b, point, normal)
    d = np.linalg.norm(P[:, :, None, :] - X[:, None, :, :], axis=-1)  # (k, 4, 6)
    d = np.where(np.isnan(d), np.inf, d)
    assert np.all(d.min(axis=2)[~np.isnan(P[:, :, 0])] <= EXACT * scale)
    assert np.all(d.min(axis=1)[~np.isnan(X[:, :, 0])] <= EXACT * scale)
    assert np.all(np.sum(~np.isnan(X[:, :, 0]), axis=1) == np.where(part.kind == 1, 3, 4))
    # convex, counter-clockwise about +normal: every turn has a positive cross product along n
    Q = np.where(np.isnan(P), np.roll(P, 1, axis=1), P)  # triangle: repeat v2 (its turn there is 0)
    e = np.roll(Q, -1, axis=1) - Q
    turn = np.einsum("kij,kj->ki", np.cross(e, np.roll(e, -1, axis=1)), part.normal)
    assert np.all(turn[~tri] > 0.0)
    assert np.all(turn[tri][:, [0, 3]] > 0.0)  # Q = (v0, v1, v2, v2): turns at v1 and v0
    # area = |shoelace| and positive
    shoelace = 0.5 * np.linalg.norm(np.cross(Q, np.roll(Q, -1, axis=1)).sum(axis=1), axis=1)
    np.testing.assert_allclose(part.area, shoelace, rtol=1e-10, atol=EXACT * scale**2)
    assert np.all(part.area > 0.0)
    # groups agree with the signed distances; gap vector = mean(B) − mean(A)
    sd = np.einsum("kij,kj->ki", vertices - point, part.normal)
    assert np.array_equal(part.side_b, sd >= 0.0)
    nb = part.side_b.sum(1, keepdims=True)
    xb = np.where(part.side_b[:, :, None], vertices, 0).sum(1) / nb
    xa = np.where(part.side_b[:, :, None], 0, vertices).sum(1) / (4 - nb)
    np.testing.assert_allclose(part.gap_vector, xb - xa, atol=EXACT * scale)


# ---------------------------------------------------------------------------------------------------------
# hand-computed tetrahedra


def test_type_one_hand_computed():
    """Unit right tet cut by x = 0.5: node 1 alone on the + side. All values are exact binary fractions
    or thirds, so tolerance 1e-12 (rounding only)."""
    p = cut_tetrahedra(UNIT_TET, [0.5, 0, 0], [2.0, 0, 0])  # non-unit normal is normalised
    assert len(p) == 1 and p.cells.tolist() == [0]
    assert p.kind.tolist() == [1]
    assert p.side_b.tolist() == [[False, True, False, False]]
    np.testing.assert_allclose(p.normal, [[1, 0, 0]], atol=EXACT)
    np.testing.assert_allclose(p.area, [1 / 8], atol=EXACT)
    tri = p.polygon[0, :3]
    expected = np.array([[0.5, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5]])
    assert np.isnan(p.polygon[0, 3]).all()
    # same vertex set, cyclic and counter-clockwise seen from +x
    assert sorted(map(tuple, np.round(tri, 12))) == sorted(map(tuple, expected))
    assert np.cross(tri[1] - tri[0], tri[2] - tri[1]) @ [1, 0, 0] > 0
    # d = x1 − mean(x0, x2, x3) = (1, 0, 0) − (0, 1/3, 1/3)
    np.testing.assert_allclose(p.gap_vector, [[1, -1 / 3, -1 / 3]], atol=EXACT)
    np.testing.assert_allclose(p.centroid, [[0.5, 1 / 6, 1 / 6]], atol=EXACT)


def test_type_one_lone_node_on_minus_side():
    """Plane z = 0.25 with normal −z: node 3 (z = 1) alone on the − side (group A), three in B.
    Triangle (0.75,0,0.25),(0,0.75,0.25),(0,0,0.25): legs 0.75 → area 0.28125. Tolerance 1e-12."""
    p = cut_tetrahedra(UNIT_TET, [0, 0, 0.25], [0, 0, -1])
    assert p.kind.tolist() == [1] and p.side_b.tolist() == [[True, True, True, False]]
    np.testing.assert_allclose(p.area, [0.5 * 0.75**2], atol=EXACT)
    # d = mean(x0, x1, x2) − x3 = (1/3, 1/3, 0) − (0, 0, 1)
    np.testing.assert_allclose(p.gap_vector, [[1 / 3, 1 / 3, -1]], atol=EXACT)
    check_polygons(p, UNIT_TET, np.array([0, 0, 0.25]), np.array([0, 0, -1.0]))


def test_type_two_hand_computed():
    """Unit right tet cut by x + y = 0.5: nodes 1, 2 on the + side, 0, 3 on the − side (2|2).
    Crossings: 0–1 (0.5,0,0), 0–2 (0,0.5,0), 3–2 (0,0.5,0.5), 3–1 (0.5,0,0.5): a rectangle of
    sides √2/2 (along (−1,1,0)) and 1/2 (along z), area √2/4. Tolerance 1e-12."""
    n = np.array([1.0, 1.0, 0.0]) / np.sqrt(2)
    p = cut_tetrahedra(UNIT_TET, [0.5, 0, 0], [1, 1, 0])
    assert p.kind.tolist() == [2]
    assert p.side_b.tolist() == [[False, True, True, False]]
    np.testing.assert_allclose(p.normal, [n], atol=EXACT)
    np.testing.assert_allclose(p.area, [np.sqrt(2) / 4], atol=EXACT)
    quad = p.polygon[0]
    expected = {(0.5, 0, 0), (0, 0.5, 0), (0, 0.5, 0.5), (0.5, 0, 0.5)}
    assert set(map(tuple, np.round(quad, 12) + 0.0)) == expected
    # cyclic: the two diagonals are (0.5,0,0)-(0,0.5,0.5) and (0,0.5,0)-(0.5,0,0.5), both of length √3/2
    np.testing.assert_allclose(np.linalg.norm(quad[2] - quad[0]), np.sqrt(0.75), atol=EXACT)
    np.testing.assert_allclose(np.linalg.norm(quad[3] - quad[1]), np.sqrt(0.75), atol=EXACT)
    # d = mean(x1, x2) − mean(x0, x3) = (0.5, 0.5, 0) − (0, 0, 0.5)
    np.testing.assert_allclose(p.gap_vector, [[0.5, 0.5, -0.5]], atol=EXACT)
    np.testing.assert_allclose(p.centroid, [[0.25, 0.25, 0.25]], atol=EXACT)
    check_polygons(p, UNIT_TET, np.array([0.5, 0, 0]), n)


def test_type_two_general_quad_hand_computed():
    """Tet (0,0,0),(1,0,0),(0,2,0),(1,0,2) cut by y + z = 1: s ∝ −1, −1, +1, +1 (2|2, A = {0, 1}).
    Crossings: 0–2 (0,1,0), 0–3 (0.5,0,1), 1–3 (1,0,1), 1–2 (0.5,1,0), a parallelogram; its diagonals
    (1,−1,1) and (0,1,−1) give area ½|(0,1,1)| = √2/2. Tolerance 1e-12."""
    T = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 2, 0], [1, 0, 2]]])
    n = np.array([0, 1.0, 1.0]) / np.sqrt(2)
    p = cut_tetrahedra(T, [0, 1, 0], n)
    assert p.kind.tolist() == [2] and p.side_b.tolist() == [[False, False, True, True]]
    np.testing.assert_allclose(p.area, [np.sqrt(2) / 2], atol=EXACT)
    expected = {(0, 1, 0), (0.5, 0, 1), (1, 0, 1), (0.5, 1, 0)}
    assert set(map(tuple, np.round(p.polygon[0], 12) + 0.0)) == expected
    # d = mean(x2, x3) − mean(x0, x1) = (0.5, 1, 1) − (0.5, 0, 0)
    np.testing.assert_allclose(p.gap_vector, [[0, 1, 1]], atol=EXACT)
    check_polygons(p, T, np.array([0, 1.0, 0]), n)


def test_uncut_and_broadcasting():
    """A plane missing the tet cuts nothing; per-cell planes broadcast; labels come from `cells`."""
    assert len(cut_tetrahedra(UNIT_TET, [0, 0, 2], [0, 0, 1])) == 0
    assert len(cut_tetrahedra(UNIT_TET, [0, 0, -2], [0, 0, 1])) == 0
    T = np.concatenate([UNIT_TET, UNIT_TET + 10.0, UNIT_TET])
    pts = np.array([[0.5, 0, 0], [10.5, 0, 0], [0, 0, 5]])
    p = cut_tetrahedra(T, pts, [1, 0, 0], cells=np.array([7, 8, 9]))
    assert p.cells.tolist() == [7, 8]
    np.testing.assert_allclose(p.area, [1 / 8, 1 / 8], atol=EXACT)
    assert cells_cut_by_plane(T, pts, [1, 0, 0]).tolist() == [True, True, False]
    with pytest.raises(ValueError, match="normal"):
        cut_tetrahedra(UNIT_TET, [0, 0, 0], [0, 0, 0])
    with pytest.raises(ValueError, match="vertices"):
        cut_tetrahedra(np.zeros((2, 3, 3)), [0, 0, 0], [0, 0, 1])
    with pytest.raises(ValueError, match="cells"):
        cut_tetrahedra(UNIT_TET, [0.5, 0, 0], [1, 0, 0], cells=[1, 2])


def test_gap_vector_gives_p1_jump():
    """For a linear (P1) field u = G x + c, mean_B(u) − mean_A(u) = G d exactly (rounding: 1e-12)."""
    rng = np.random.default_rng(3)
    T = rng.random((50, 4, 3))
    c = T.mean(axis=1)
    n = rng.normal(size=(50, 3))
    p = cut_tetrahedra(T, c, n)
    G, u0 = rng.normal(size=(3, 3)), rng.normal(size=3)
    u = T[p.cells] @ G.T + u0
    b = p.side_b[:, :, None]
    jump = (u * b).sum(1) / b.sum(1) - (u * ~b).sum(1) / (~b).sum(1)
    np.testing.assert_allclose(jump, p.gap_vector @ G.T, atol=EXACT)


# ---------------------------------------------------------------------------------------------------------
# random tets: polygon properties, vectorisation


def test_random_tets_polygon_properties_and_speed():
    """1e5 random tets, each cut by a random plane through a random interior point (so every tet is
    cut). Checks the polygon properties on all of them; prints the time (no timing assertion)."""
    rng = np.random.default_rng(0)
    k = 100_000
    T = rng.random((k, 4, 3))
    w = rng.dirichlet(np.ones(4), size=k)
    pts = np.einsum("ki,kij->kj", w, T)
    nrm = rng.normal(size=(k, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    t0 = time.perf_counter()
    p = cut_tetrahedra(T, pts, nrm)
    dt = time.perf_counter() - t0
    print(f"cut_tetrahedra: {k} random tets in {dt:.3f} s")
    assert len(p) == k
    assert set(np.unique(p.kind)) == {1, 2}
    check_polygons(p, T[p.cells], pts[p.cells], nrm[p.cells])


# ---------------------------------------------------------------------------------------------------------
# box meshes: sum of section areas = cross-section of the box


@pytest.mark.parametrize("split", [5, 6])
def test_box_sum_of_areas_gentle_plane(split):
    """A gently inclined plane crossing only the four vertical box edges: the cross-section is a
    parallelogram of area Lx·Ly·|n|/|n_z|, exact. Tolerance 1e-12 (rounding of ~1000 terms)."""
    L = (1.0, 1.3, 1.1)
    pts, cells = box_mesh((5, 4, 6), L, split=split)
    V = pts[cells]
    assert np.all(np.abs(signed_volumes(V)) > 0)
    n = np.array([0.13, 0.21, 1.0])
    c = np.array(L) / 2 + [0.0, 0.0, 0.0123]
    p = cut_tetrahedra(V, c, n)
    np.testing.assert_allclose(p.area.sum(), L[0] * L[1] * np.linalg.norm(n) / n[2], rtol=0, atol=EXACT)
    check_polygons(p, V[p.cells], c, n / np.linalg.norm(n))


@pytest.mark.parametrize("split", [5, 6])
@pytest.mark.parametrize("perturb", [False, True])
def test_box_sum_of_areas_oblique_plane(split, perturb):
    """A generic oblique plane crossing edges of all three directions (hexagonal cross-section), on the
    structured mesh and on a randomly perturbed one (interior nodes moved by up to 0.15 h: still a
    conforming mesh of the same box). Reference: the box cross-section computed without the mesh.
    Tolerance 1e-12."""
    lo, L = np.array([-0.5, 0.0, 0.2]), np.array([1.0, 1.2, 0.9])
    pts, cells = box_mesh((6, 7, 5), L, lo, split=split)
    if perturb:
        rng = np.random.default_rng(1)
        interior = np.all((pts > lo + 1e-9) & (pts < lo + L - 1e-9), axis=1)
        h = L / np.array([6, 7, 5])
        pts = pts.copy()
        pts[interior] += rng.uniform(-0.15, 0.15, (interior.sum(), 3)) * h
        vol0 = signed_volumes(box_mesh((6, 7, 5), L, lo, split=split)[0][cells])
        assert np.all(np.sign(signed_volumes(pts[cells])) == np.sign(vol0))
    V = pts[cells]
    n = np.array([0.8, -0.5, 0.6])
    c = lo + L / 2 + [0.01, 0.02, -0.03]
    p = cut_tetrahedra(V, c, n)
    ref = box_section_area(lo, lo + L, c, n)
    assert abs(p.area.sum() - ref) <= EXACT
    check_polygons(p, V[p.cells], c, n / np.linalg.norm(n))
    assert np.array_equal(cells_cut_by_plane(V, c, n), np.isin(np.arange(len(cells)), p.cells))


# ---------------------------------------------------------------------------------------------------------
# planes through mesh nodes


@pytest.mark.parametrize("split", [5, 6])
@pytest.mark.parametrize(
    "point, normal",
    [
        ((0, 0, 0.5), (0, 0, 1)),  # a grid plane (mesh faces), through nodes
        ((0, 0, 0.5), (0, 0, -1)),  # same, opposite orientation
        ((0, 0, 0), (1, -1, 0)),  # the diagonal plane x = y (faces of the 6-tet split)
        ((1, 0, 0), (1, 1, 0)),  # x + y = 1: through nodes and edges, not along faces
        ((1.5, 0, 0), (1, 1, 1)),  # x + y + z = 1.5: through nodes, generic otherwise
        ((0, 0, 0.5 + 1e-13), (0, 0, 1)),  # within the snap tolerance (1e-10·h) of the grid plane
        ((0, 0, 0.5 - 1e-13), (0, 0, 1)),
    ],
)
def test_plane_through_nodes_covers_section_once(split, point, normal):
    """A plane through mesh nodes: cut set nonempty, every section of positive area, and the areas sum
    to the box cross-section exactly (each point of the plane covered once, a face in the plane
    counted once). Tolerance 1e-12 (rounding; a doubly counted or missing face would be ≥ 0.02)."""
    lo, L = np.zeros(3), np.array([2.0, 2.0, 1.0])
    pts, cells = box_mesh((4, 4, 4), L, lo, split=split)  # h = 0.5, 0.5, 0.25: nodes on all planes above
    V = pts[cells]
    point, normal = np.array(point, float), np.array(normal, float)
    p = cut_tetrahedra(V, point, normal)
    assert len(p) > 0
    assert np.all(p.area > 1e-3)  # no degenerate sliver: the smallest sections here are O(h²), h = 0.25
    ref = box_section_area(lo, lo + L, point, normal)
    assert abs(p.area.sum() - ref) <= EXACT
    # polygon vertices on the plane (up to the snap tolerance 1e-10·h) and cyclic/convex
    unit = normal / np.linalg.norm(normal)
    s = np.einsum("kij,kj->ki", p.polygon - point, p.normal)
    assert np.nanmax(np.abs(s)) <= 1e-9
    Q = np.where(np.isnan(p.polygon), np.roll(p.polygon, 1, axis=1), p.polygon)
    e = np.roll(Q, -1, axis=1) - Q
    turn = np.einsum("kij,kj->ki", np.cross(e, np.roll(e, -1, axis=1)), p.normal)
    assert np.all(turn >= -EXACT)
    np.testing.assert_allclose(p.normal, np.broadcast_to(unit, p.normal.shape), atol=EXACT)
    # the snap rule: every node within 1e-10·h of the plane is in group B
    sd = (V[p.cells] - point) @ unit
    assert np.all(p.side_b[sd > 1e-9]) and not np.any(p.side_b[sd < -1e-9])


@pytest.mark.parametrize("split", [5, 6])
@pytest.mark.parametrize("offset", [1e-6, -1e-6, 1e-9, -1e-9])
def test_plane_just_off_nodes(split, offset):
    """A plane just off a grid plane (beyond the snap tolerance 1e-10·h): an ordinary cut with slivers
    of width |offset| and corner triangles of area ~offset², all kept, summing to the cross-section.
    Tolerance 1e-12."""
    pts, cells = box_mesh((4, 4, 4), (2.0, 2.0, 1.0), split=split)
    p = cut_tetrahedra(pts[cells], [0, 0, 0.5 + offset], [0, 0, 1])
    assert np.all(p.area > 0)
    assert abs(p.area.sum() - 4.0) <= EXACT
    check_polygons(p, pts[cells][p.cells], [0, 0, 0.5 + offset], [0, 0, 1.0])


@pytest.mark.parametrize("split", [5, 6])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_flaw_plane_on_mesh_face_plane_is_one_clean_layer(split, sign):
    """z = 0.5 is a grid plane. The cut cells are exactly the cells on the − side that own a face in
    the plane; each section is that face (Type I, B = its three nodes); the faces tile the plane's
    square once: 2·nx·ny distinct triangles, every interior edge shared by exactly two of them and every
    boundary edge by one (a connected, watertight layer). Exact integer checks."""
    nx = ny = 4
    pts, cells = box_mesh((nx, ny, 4), (1.0, 1.0, 1.0), split=split)
    V = pts[cells]
    p = cut_tetrahedra(V, [0, 0, 0.5], [0, 0, sign])
    assert np.all(p.kind == 1) and np.all(p.n_vertices == 3)
    on = np.isclose(pts[:, 2], 0.5, rtol=0, atol=1e-12)
    cut_nodes = cells[p.cells]
    assert np.array_equal(on[cut_nodes], p.side_b)  # B = the three nodes on the plane
    lone = cut_nodes[~p.side_b]
    assert np.all(sign * (pts[lone, 2] - 0.5) < 0)  # the fourth node is on the − side
    # every cell owning a face in the plane with its fourth node on the − side, and only those
    owns_face = on[cells].sum(1) == 3
    minus = (sign * (pts[cells, 2] - 0.5) < -1e-12).any(1)
    assert np.array_equal(np.sort(p.cells), np.flatnonzero(owns_face & minus))
    faces = np.sort(cut_nodes[p.side_b].reshape(-1, 3), axis=1)
    assert len(np.unique(faces, axis=0)) == len(faces) == 2 * nx * ny
    edges = np.sort(faces[:, [[0, 1], [1, 2], [0, 2]]].reshape(-1, 2), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    mid = pts[uniq].mean(axis=1)
    boundary = np.any(np.isclose(mid[:, :2], 0.0) | np.isclose(mid[:, :2], 1.0), axis=1)
    assert np.all(count[boundary] == 1) and np.all(count[~boundary] == 2)
    np.testing.assert_allclose(p.area.sum(), 1.0, rtol=0, atol=EXACT)


def test_node_on_plane_cases_single_tet():
    """The node-on-plane rule on the unit tet (on-plane nodes go to group B, + side):
    face in plane & 4th node +: not cut; face in plane & 4th node −: cut, section = face;
    edge in plane, other two −: not cut (zero area); edge in plane, one + one −: Type I triangle;
    one node on plane, others −: not cut; one on plane, one +, two −: 2|2 grouping with a triangular
    section (kind 2, 3 vertices). Areas are exact fractions: tolerance 1e-12."""
    T = UNIT_TET
    assert len(cut_tetrahedra(T, [0, 0, 0], [0, 0, 1])) == 0
    p = cut_tetrahedra(T, [0, 0, 0], [0, 0, -1])
    assert p.kind.tolist() == [1] and p.side_b.tolist() == [[True, True, True, False]]
    np.testing.assert_allclose(p.area, [0.5], atol=EXACT)
    assert len(cut_tetrahedra(T, [1, 0, 0], [1, 1, 0])) == 0  # x + y = 1 holds edge 1–2; 0, 3 on −
    p = cut_tetrahedra(T, [0, 0, 0], [1, -1, 0])  # x = y holds edge 0–3; node 1 +, node 2 −
    assert p.kind.tolist() == [1] and p.side_b.tolist() == [[True, True, False, True]]
    np.testing.assert_allclose(p.area, [np.sqrt(2) / 4], atol=EXACT)  # triangle (0,0,0),(.5,.5,0),(0,0,1)
    assert len(cut_tetrahedra(T, [0, 0, 1], [0, 0, 1])) == 0  # touches node 3 only
    # plane 2x + y = 1 through node 2 only: s ∝ −1, +1, 0, −1 → B = {1, 2}, A = {0, 3}
    n = np.array([2.0, 1.0, 0.0])
    p = cut_tetrahedra(T, [0, 1, 0], n)
    assert p.kind.tolist() == [2] and p.side_b.tolist() == [[False, True, True, False]]
    assert p.n_vertices.tolist() == [3]
    # section: node 2, (0.5, 0, 0) on edge 0–1, (0.5, 0, 0.5) on edge 3–1
    verts = p.polygon[0, :3]
    assert set(map(tuple, np.round(verts, 12) + 0.0)) == {(0, 1, 0), (0.5, 0, 0), (0.5, 0, 0.5)}
    a = 0.5 * np.linalg.norm(np.cross([0.5, -1, 0], [0.5, -1, 0.5]))
    np.testing.assert_allclose(p.area, [a], atol=EXACT)
    assert np.cross(verts[1] - verts[0], verts[2] - verts[1]) @ n > 0


# ---------------------------------------------------------------------------------------------------------
# flaws


def _frame_points(f: Flaw, uvw):
    uvw = np.asarray(uvw, float)
    return f.center + uvw[:, :1] * f.axis + uvw[:, 1:2] * f.axis2 + uvw[:, 2:] * f.normal


def test_flaw_frame_and_distances():
    """Frame is orthonormal and right-handed; coordinates round-trip. Tolerance 1e-12 (rounding)."""
    n = inclined_normal(30, 40)
    f = rectangle([1, 2, 3], 5 * n, [1, 0, 0], 0.4, 0.2)  # non-unit normal, axis not in the plane
    np.testing.assert_allclose(np.linalg.norm(f.normal), 1, atol=EXACT)
    np.testing.assert_allclose(f.normal, n, atol=EXACT)
    np.testing.assert_allclose([f.axis @ f.normal, np.linalg.norm(f.axis)], [0, 1], atol=EXACT)
    np.testing.assert_allclose(np.cross(f.axis, f.axis2), f.normal, atol=EXACT)
    uvw = np.random.default_rng(2).normal(size=(20, 3))
    x = _frame_points(f, uvw)
    np.testing.assert_allclose(f.in_plane_coords(x), uvw[:, :2], atol=EXACT)
    np.testing.assert_allclose(f.signed_distance(x), uvw[:, 2], atol=EXACT)
    assert f.signed_distance(np.array([1.0, 2, 3])).shape == ()


def test_flaw_contains_and_area():
    """contains() tests the projection (the normal offset is irrelevant); areas to rounding (1e-14)."""
    n, ax = inclined_normal(60, -25), dip_vector(60, -25)
    r = rectangle([0, 0, 0], n, ax, 0.5, 0.2)
    e = ellipse([0, 0, 0], n, ax, 0.5, 0.2)
    d = disc([0, 0, 0], n, 0.3)
    uvw = np.array(
        [
            [0, 0, 5],
            [0.49, 0.19, -1],
            [0.51, 0, 0],
            [0, 0.21, 0],
            [0.45, 0.15, 0],
            [0.29, 0, 0.2],
            [0.2, 0.19, 0],
        ]
    )
    assert r.contains(_frame_points(r, uvw)).tolist() == [True, True, False, False, True, True, True]
    assert e.contains(_frame_points(e, uvw)).tolist() == [True, False, False, False, False, True, False]
    assert d.contains(_frame_points(d, uvw)).tolist() == [True, False, False, True, False, True, True]
    np.testing.assert_allclose([r.area, e.area, d.area], [0.4, np.pi * 0.1, np.pi * 0.09], rtol=1e-14)
    assert d.half_lengths == (0.3, 0.3) and d.shape == "disc"
    # random points: ellipse ⊂ rectangle of the same half lengths; disc = ellipse with a = b
    x = np.random.default_rng(4).uniform(-0.6, 0.6, (5000, 3))
    assert np.all(r.contains(x)[e.contains(x)])
    e2 = ellipse(d.center, d.normal, d.axis, 0.3, 0.3)
    assert np.array_equal(d.contains(x), e2.contains(x))


def test_flaw_validation_and_immutability():
    n = [0, 0, 1]
    with pytest.raises(ValueError, match="shape"):
        Flaw("square", [0, 0, 0], n, [1, 0, 0], (1, 1))
    with pytest.raises(ValueError, match="normal"):
        rectangle([0, 0, 0], [0, 0, 0], [1, 0, 0], 1, 1)
    with pytest.raises(ValueError, match="axis"):
        rectangle([0, 0, 0], n, [0, 0, 3], 1, 1)
    with pytest.raises(ValueError, match="center"):
        rectangle([0, 0], n, [1, 0, 0], 1, 1)
    with pytest.raises(ValueError, match="a must be"):
        rectangle([0, 0, 0], n, [1, 0, 0], -1, 1)
    with pytest.raises(ValueError, match="b must be"):
        ellipse([0, 0, 0], n, [1, 0, 0], 1, np.inf)
    with pytest.raises(ValueError, match="radius"):
        disc([0, 0, 0], n, 0)
    with pytest.raises(ValueError, match="half_lengths"):
        Flaw("disc", [0, 0, 0], n, [1, 0, 0], (1, 2))
    with pytest.raises(ValueError, match="half_lengths"):
        Flaw("ellipse", [0, 0, 0], n, [1, 0, 0], (1, 0))
    with pytest.raises(ValueError, match="dip_deg"):
        inclined_normal(95)
    f = disc([0, 0, 0], n, 1.0, pressurised=True, name="penny")
    assert f.pressurised and f.name == "penny"
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.half_lengths = (2, 2)
    with pytest.raises(ValueError):
        f.center[0] = 1.0  # read-only array
    assert "disc" in flaws.SHAPES


def test_inclined_normal_convention():
    """z up; dip from horizontal towards the direction at angle φ from +x. Tolerance 1e-12."""
    np.testing.assert_allclose(inclined_normal(0), [0, 0, 1], atol=EXACT)
    np.testing.assert_allclose(inclined_normal(90), [1, 0, 0], atol=EXACT)
    np.testing.assert_allclose(inclined_normal(30, 90), [0, 0.5, np.sqrt(3) / 2], atol=EXACT)
    np.testing.assert_allclose(dip_vector(30, 0), [np.sqrt(3) / 2, 0, -0.5], atol=EXACT)
    for dip, ddir in [(0, 0), (20, 10), (45, 200), (90, -30)]:
        B = np.array([dip_vector(dip, ddir), strike_vector(dip, ddir), inclined_normal(dip, ddir)])
        np.testing.assert_allclose(B @ B.T, np.eye(3), atol=EXACT)
        np.testing.assert_allclose(np.cross(B[0], B[1]), B[2], atol=EXACT)
        assert B[0][2] <= 0  # the dip vector points down (or is horizontal)


# ---------------------------------------------------------------------------------------------------------
# flaw_cut on meshes


def test_flaw_cut_rectangle_on_mesh_plane_is_exact():
    """An axis-aligned rectangle on the grid plane z = 0.5 with edges on grid lines: every face
    triangle's centroid is strictly in or out, so the cut area is exactly 4ab and the cut cells form
    one layer below the plane. Tolerance 1e-12."""
    pts, cells = box_mesh((8, 8, 8), split=5)
    V = pts[cells]
    f = rectangle([0.5, 0.5, 0.5], [0, 0, 1], [1, 0, 0], 0.25, 0.375)
    p = flaw_cut(V, f)
    np.testing.assert_allclose(p.area.sum(), f.area, rtol=0, atol=EXACT)
    assert np.all(p.kind == 1) and np.all(pts[cells[p.cells], 2] <= 0.5 + 1e-12)
    assert np.all(f.contains(p.centroid))
    full = cut_tetrahedra(V, f.center, f.normal)
    assert set(p.cells) <= set(full.cells) and len(p) < len(full)


def test_flaw_cut_disc_converges_to_pi_r2():
    """An inclined, off-centre disc in a box mesh: cut cells are those whose section centroid projects
    inside the disc, so the cut area misses/overshoots a staircase band of width ~h along the rim:
    |error| = O(h/r). Bound: within 10 % at 12 cells per side (h/r ≈ 0.33), and the error at 24 cells
    per side smaller than at 6."""
    f = disc([0.03, -0.02, 0.05], inclined_normal(35, 20), 0.5, pressurised=True)
    errs = []
    for m in (6, 12, 24):
        pts, cells = box_mesh((m, m, m), (2.0, 2.0, 2.0), (-1.0, -1.0, -1.0), split=5)
        p = flaw_cut(pts[cells], f)
        errs.append(abs(p.area.sum() / f.area - 1))
        assert np.all(f.contains(p.centroid))
    print("disc area relative errors at 6, 12, 24 cells per side:", errs)
    assert errs[1] < 0.10 and errs[2] < 0.10
    assert errs[2] < errs[0]


def test_flaw_cut_inclined_rectangle():
    """An inclined rectangle: the cut area approaches 4ab (staircase error O(h/a), bound 10 % at
    h = 1/16 for a = 0.3, b = 0.2)."""
    n, ax = inclined_normal(40, 30), dip_vector(40, 30)
    f = rectangle([0.5, 0.52, 0.48], n, ax, 0.3, 0.2)
    pts, cells = box_mesh((16, 16, 16), split=6)
    p = flaw_cut(pts[cells], f)
    assert abs(p.area.sum() / f.area - 1) < 0.10
    check_polygons(p, pts[cells][p.cells], f.center, f.normal)


# ---------------------------------------------------------------------------------------------------------
# Partition containers


def test_partition_empty_select_merge():
    T = np.concatenate([UNIT_TET, UNIT_TET + [2.0, 0, 0], UNIT_TET + [4.0, 0, 0]])
    a = cut_tetrahedra(T[:2], [0, 0, 0.5], [0, 0, 1], cells=np.array([5, 1]))
    b = cut_tetrahedra(T[1:], [0, 0, 0.25], [0, 0, 1], cells=np.array([1, 3]))
    m = merge(a, b)
    assert m.cells.tolist() == [1, 3, 5]
    i1 = np.flatnonzero(a.cells == 1)[0]
    np.testing.assert_array_equal(m.polygon[0], a.polygon[i1])  # cell 1 keeps a's (first) entry
    np.testing.assert_allclose(m.area, [0.125, 0.5 * 0.75**2, 0.125], atol=EXACT)
    e = Partition.empty()
    assert len(e) == 0 and e.polygon.shape == (0, 4, 3) and e.centroid.shape == (0, 3)
    assert merge(e, e).cells.size == 0
    assert merge(e, b).cells.tolist() == [1, 3]
    s = m.select(m.cells > 2)
    assert s.cells.tolist() == [3, 5] and s.side_b.shape == (2, 4)
    assert m.select(np.array([2])).cells.tolist() == [5]
    with pytest.raises(ValueError, match="shape"):
        m.select(np.array([True]))
    with pytest.raises(ValueError, match="normal"):
        Partition(
            np.zeros(1),
            np.zeros((2, 3)),
            np.zeros((1, 4), bool),
            np.ones(1),
            np.zeros((1, 4, 3)),
            np.zeros(1),
            np.zeros((1, 3)),
        )
    assert len(cut_tetrahedra(np.zeros((0, 4, 3)), [0, 0, 0], [0, 0, 1])) == 0
