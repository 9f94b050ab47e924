"""Mesh generators: 5-tet structured boxes (numpy and DOLFINx level) and the cached gmsh cylinder/prism.

Runs serially and under `mpirun -n 2` (every DOLFINx-level quantity is reduced over MPI.COMM_WORLD).
Small meshes only; the paper-size gmsh meshes are checked only with ROCKFRAC_PAPER_MESHES=1.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from meshes import box_cell_count, box_points_cells, grid_spacing, signed_volumes
from meshes.cache import cache_key, mesh_cache_dir
from meshes.gmsh_shapes import disc_distance_expression

COMM = MPI.COMM_WORLD

# The paper's grids (docs/design.md §11) and their stated tetrahedron counts.
PAPER_GRIDS = [
    ((12, 24, 34), 41_745),
    ((26, 26, 26), 78_125),
    ((32, 32, 32), 148_955),
    ((30, 44, 30), 180_815),
]


def _faces(cells: np.ndarray) -> np.ndarray:
    """All 4·M triangular faces as sorted vertex triples."""
    f = cells[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3)
    return np.sort(f, axis=1)


# ---------------------------------------------------------------- numpy level (exact integer checks)


@pytest.mark.parametrize(("nodes", "expected"), PAPER_GRIDS)
def test_paper_cell_counts(nodes, expected):
    """Exact (integer): the 5-tet split reproduces the paper's counts, (nx−1)(ny−1)(nz−1)·5."""
    points, cells = box_points_cells((1.0, 2.0, 3.0), nodes)
    assert cells.shape == (expected, 4) and cells.dtype == np.int64
    assert points.shape == (math.prod(nodes), 3)
    assert box_cell_count(nodes) == expected


@pytest.mark.parametrize("nodes", [(2, 2, 2), (3, 2, 2), (2, 5, 3), (4, 4, 4), (5, 3, 7)])
def test_small_cell_counts(nodes):
    """Exact (integer), including odd/even node counts where the checkerboard parity flips."""
    nx, ny, nz = nodes
    _, cells = box_points_cells((1.0, 1.0, 1.0), nodes)
    assert len(cells) == (nx - 1) * (ny - 1) * (nz - 1) * 5
    assert len(np.unique(cells, axis=0)) == len(cells)  # no duplicated tetrahedron


def test_node_numbering_and_spacing():
    """Node (i, j, k) is index i + nx·(j + ny·k) at origin + (i hx, j hy, k hz); 1e-14 absolute (linspace)."""
    L, n, x0 = (2.0, 3.0, 5.0), (5, 4, 3), (1.0, -2.0, 0.5)
    points, _ = box_points_cells(L, n, x0)
    h = grid_spacing(L, n)
    assert np.allclose(h, (0.5, 1.0, 2.5), rtol=0, atol=1e-15)
    for i, j, k in [(0, 0, 0), (4, 0, 0), (1, 2, 1), (4, 3, 2)]:
        expect = np.array(x0) + np.array([i, j, k]) * h
        assert np.allclose(points[i + n[0] * (j + n[1] * k)], expect, rtol=0, atol=1e-14)


@pytest.mark.parametrize("nodes", [(2, 2, 2), (3, 4, 5), (6, 5, 4)])
def test_conformity(nodes):
    """Exact (integer): every face is shared by 1 or 2 tets; the faces used once are exactly the 2 triangles
    per boundary quad of the box (so neighbouring hexahedra split their common face alike)."""
    L, x0 = np.array([1.0, 2.0, 0.5]), np.array([0.3, -1.0, 2.0])
    points, cells = box_points_cells(L, nodes, x0)
    faces, counts = np.unique(_faces(cells), axis=0, return_counts=True)
    assert counts.max() == 2
    boundary = faces[counts == 1]
    nx, ny, nz = (m - 1 for m in nodes)
    assert len(boundary) == 2 * 2 * (nx * ny + ny * nz + nx * nz)
    # Each boundary face lies in one box face plane: its three vertices share a coordinate equal to
    # x0_d or x0_d + L_d (coordinates from linspace: compare with 1e-12 absolute).
    x = points[boundary]  # (F, 3 vertices, 3 coords)
    on_plane = np.zeros(len(boundary), dtype=bool)
    for d in range(3):
        for value in (x0[d], x0[d] + L[d]):
            on_plane |= np.all(np.abs(x[:, :, d] - value) < 1e-12, axis=1)
    assert on_plane.all()
    # Interior faces: Euler-style check that the count matches 4M = F_boundary + 2 F_interior.
    assert 4 * len(cells) == len(boundary) + 2 * np.count_nonzero(counts == 2)


@pytest.mark.parametrize("nodes", [(2, 2, 2), (4, 3, 5), (12, 24, 34)])
def test_volumes_positive_and_sum(nodes):
    """All signed volumes > 0 (right-handed); their sum equals Lx·Ly·Lz to 1e-12 relative (round-off of
    ~1e5 determinants), and each hexahedron splits into a central tet of 1/3 and four of 1/6."""
    L = (0.7, 1.3, 2.9)
    points, cells = box_points_cells(L, nodes, origin=(-1.0, 2.0, 3.0))
    v = signed_volumes(points, cells)
    assert v.min() > 0.0
    assert abs(v.sum() - math.prod(L)) <= 1e-12 * math.prod(L)
    hex_volume = math.prod(grid_spacing(L, nodes))
    shares = np.sort(v.reshape(-1, 5) / hex_volume, axis=1)
    assert np.allclose(shares, [1 / 6, 1 / 6, 1 / 6, 1 / 6, 1 / 3], rtol=1e-10, atol=0)


def test_bad_arguments():
    with pytest.raises(ValueError):
        box_points_cells((1.0, 1.0, 1.0), (1, 2, 2))
    with pytest.raises(ValueError):
        box_points_cells((1.0, -1.0, 1.0), (2, 2, 2))


# ---------------------------------------------------------------- DOLFINx level (serial and 2 ranks)


def _global_counts(domain) -> tuple[int, int]:
    return domain.topology.index_map(3).size_global, domain.topology.index_map(0).size_global


def _volume(domain) -> float:
    import ufl

    from rockfrac_fx import compat

    return compat.assemble_scalar(compat.form(1.0 * ufl.dx(domain=domain)), COMM)


def _owned_volumes_centroids(domain) -> tuple[np.ndarray, np.ndarray]:
    from rockfrac_fx import compat

    x = compat.cell_vertex_coordinates(domain)[: compat.owned_cells(domain)]
    return np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0, x.mean(axis=1)


@pytest.mark.parametrize(
    ("lengths", "nodes"), [((1.0, 2.0, 3.0), (12, 24, 34)), ((0.5, 0.5, 0.5), (4, 5, 3))]
)
def test_box_mesh_dolfinx(lengths, nodes):
    """Global cells/vertices exact (integers); ∫1 dx = Lx·Ly·Lz to 1e-12 relative (sum over ranks of
    ~4e4 cell volumes in double precision, observed ~2e-13)."""
    from meshes import box_mesh

    domain = box_mesh(COMM, lengths, nodes, origin=(0.1, 0.2, 0.3))
    assert _global_counts(domain) == (box_cell_count(nodes), math.prod(nodes))
    exact = math.prod(lengths)
    assert abs(_volume(domain) - exact) <= 1e-12 * exact


def test_box_mesh_original_cell_index():
    """Cell with original index i is tetrahedron i of box_points_cells on any number of ranks (the key
    heterogeneity fields use): centroids agree to 1e-12 absolute (same coordinates, different sums)."""
    from meshes import box_mesh
    from rockfrac_fx import compat

    lengths, nodes = (1.0, 1.0, 2.0), (4, 4, 6)
    points, cells = box_points_cells(lengths, nodes)
    domain = box_mesh(COMM, lengths, nodes)
    _, centroids = _owned_volumes_centroids(domain)
    original = compat.original_cell_index(domain)[: compat.owned_cells(domain)]
    assert np.allclose(centroids, points[cells[original]].mean(axis=1), rtol=0, atol=1e-12)
    assert COMM.allreduce(len(original), op=MPI.SUM) == len(cells)


# ---------------------------------------------------------------- gmsh shapes and the cache


@pytest.fixture
def cache_dir(tmp_path) -> Path:
    """A fresh cache directory shared by all ranks (rank 0's tmp_path; only rank 0 touches it)."""
    return Path(COMM.bcast(str(tmp_path), root=0))


def _cache_files(directory: Path) -> dict[str, int]:
    """{name: mtime_ns} of the files in the cache directory, as seen by rank 0, broadcast."""
    files = None
    if COMM.rank == 0:
        files = {p.name: p.stat().st_mtime_ns for p in directory.iterdir()}
    return COMM.bcast(files, root=0)


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    """$ROCKFRAC_MESH_CACHE is honoured; the key is independent of dict order and changes with any value."""
    monkeypatch.setenv("ROCKFRAC_MESH_CACHE", str(tmp_path / "m"))
    assert mesh_cache_dir() == tmp_path / "m" and (tmp_path / "m").is_dir()
    assert cache_key("k", {"a": 1.0, "b": 2.0}) == cache_key("k", {"b": 2.0, "a": 1.0})
    assert cache_key("k", {"a": 1.0}) != cache_key("k", {"a": 1.0000000001})
    assert cache_key("k", {"a": 1.0}, "4.13.1") != cache_key("k", {"a": 1.0}, "4.14.0")


def _disc_distance(x, c, n, a):
    d = x - np.asarray(c)
    n = np.asarray(n) / np.linalg.norm(n)
    dn = d @ n
    dp = np.sqrt(np.maximum((d * d).sum(axis=1) - dn**2, 0.0))
    return np.sqrt(dn**2 + np.maximum(dp - a, 0.0) ** 2)


def test_disc_distance_expression():
    """The gmsh MathEval string evaluates (in Python) to the exact disc/ball distance, 1e-12 absolute."""
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.1, 0.2, size=(200, 3))
    c, n, a = (0.05, 0.04, 0.06), (-1.0, 0.3, 1.0), 0.02

    def evaluate(expr: str, p: np.ndarray) -> float:
        env = {"x": p[0], "y": p[1], "z": p[2], "sqrt": math.sqrt, "abs": abs, "max": max}
        return eval(expr.replace("^", "**"), {"__builtins__": {}}, env)  # our own string, no builtins

    disc = disc_distance_expression(c, a, n)
    ball = disc_distance_expression(c, a, None)
    got = np.array([[evaluate(disc, p), evaluate(ball, p)] for p in pts])
    ref_ball = np.maximum(np.linalg.norm(pts - np.array(c), axis=1) - a, 0.0)
    assert np.allclose(got[:, 0], _disc_distance(pts, c, n, a), rtol=0, atol=1e-12)
    assert np.allclose(got[:, 1], ref_ball, rtol=0, atol=1e-12)


def test_cylinder_volume_and_cache(cache_dir):
    """Volume: the boundary nodes lie on the exact surface and the cylinder is convex, so the mesh is
    inscribed: 0 < πr²H − V. A chord of length h has sagitta h²/(8r), so with boundary edges up to 1.5·size
    the relative deficit is at most 2·sagitta/r = (1.5·size)²/(4r²) (5.1 % here; observed 1.05 %).
    Cache: the first call writes one .msh (+ .json) atomically (no temporary left); the second call reads
    it (same file, unchanged mtime, same global counts); cache=False writes nothing."""
    from meshes import CYLINDER_FACETS, cylinder_mesh

    H, r, size = 2.0, 0.5, 0.15
    first, _, facet_tags = cylinder_mesh(COMM, height=H, radius=r, size=size, cache=cache_dir, with_tags=True)
    exact = math.pi * r**2 * H
    deficit = (exact - _volume(first)) / exact
    assert 0.0 < deficit <= (1.5 * size) ** 2 / (4 * r**2)

    files = _cache_files(cache_dir)
    assert sorted(Path(f).suffix for f in files) == [".json", ".msh"]
    assert all(f.startswith("cylinder-") for f in files)

    second = cylinder_mesh(COMM, height=H, radius=r, size=size, cache=cache_dir)
    assert _cache_files(cache_dir) == files  # read, not rewritten
    assert _global_counts(second) == _global_counts(first)
    assert abs(_volume(second) - _volume(first)) <= 1e-14 * exact  # the same mesh, summed per rank

    # Facet tags: the three boundary groups exist and bottom + top areas equal 2·(area of the inscribed
    # bottom polygon) — checked loosely against 2πr² with the same inscribed-polygon bound.
    import ufl

    from rockfrac_fx import compat

    values = COMM.allreduce(set(np.unique(facet_tags.values).tolist()), op=MPI.BOR)
    assert values == set(CYLINDER_FACETS.values())
    ds = ufl.Measure("ds", domain=first, subdomain_data=facet_tags)
    caps = compat.assemble_scalar(
        compat.form(1.0 * ds(CYLINDER_FACETS["bottom"]) + 1.0 * ds(CYLINDER_FACETS["top"])), COMM
    )
    assert 0.0 < (2 * math.pi * r**2 - caps) / (2 * math.pi * r**2) <= (1.5 * size) ** 2 / (4 * r**2)

    third = cylinder_mesh(COMM, height=H, radius=r, size=0.2, cache=False)
    assert _cache_files(cache_dir) == files
    assert _global_counts(third)[0] < _global_counts(first)[0]


def test_prism_refinement_and_cache(cache_dir):
    """Volume exact to 1e-12 relative (planar faces: the tets partition the box). Refinement: the mean
    cell volume within refine_width of the disc flaw is at least 8× smaller than beyond
    refine_width + refine_grading (the requested size ratio 4 gives 64 for ideal sizes; gmsh sizes are
    targets and the near band holds transition cells: observed ~40). Regular-tet-equivalent edges are
    within ±50 % of the targets (observed +31 % near, +13 % far). Second call: cache hit."""
    from meshes import PRISM_FACETS, prism_mesh

    kw = {"size": 0.02, "refine_size": 0.005, "refine_radius": 0.02, "refine_width": 0.004}
    domain, _, facet_tags = prism_mesh(COMM, cache=cache_dir, with_tags=True, **kw)
    assert abs(_volume(domain) - 0.1 * 0.1 * 0.3) <= 1e-12 * 0.003

    vol, centroid = _owned_volumes_centroids(domain)
    s = math.sqrt(0.5)
    dist = _disc_distance(centroid, (0.05, 0.05, 0.15), (-s, 0.0, s), 0.02)
    near, far = dist < 0.004, dist > 0.004 + 0.02
    sums = COMM.allreduce(np.array([vol[near].sum(), near.sum(), vol[far].sum(), far.sum()]), op=MPI.SUM)
    assert sums[1] > 50 and sums[3] > 50  # both populations are meaningful
    v_near, v_far = sums[0] / sums[1], sums[2] / sums[3]
    assert v_far / v_near > 8.0

    def edge(v: float) -> float:  # edge of the regular tetrahedron of volume v
        return (6.0 * math.sqrt(2.0) * v) ** (1.0 / 3.0)

    assert 0.5 * 0.005 < edge(v_near) < 1.5 * 0.005
    assert 0.5 * 0.02 < edge(v_far) < 1.5 * 0.02

    values = COMM.allreduce(set(np.unique(facet_tags.values).tolist()), op=MPI.BOR)
    assert values == set(PRISM_FACETS.values())

    files = _cache_files(cache_dir)
    again = prism_mesh(COMM, cache=cache_dir, **kw)
    assert _cache_files(cache_dir) == files and len(files) == 2
    assert _global_counts(again) == _global_counts(domain)


def test_gmsh_errors_raise_on_every_rank(cache_dir):
    """Bad parameters raise ValueError on all ranks before any collective call (no hang)."""
    from meshes import cylinder_mesh, prism_mesh

    with pytest.raises(ValueError):
        cylinder_mesh(COMM, radius=-1.0, cache=cache_dir)
    with pytest.raises(ValueError):
        prism_mesh(COMM, refine_normal=(0.0, 0.0, 0.0), cache=cache_dir)


@pytest.mark.skipif(os.environ.get("ROCKFRAC_PAPER_MESHES") != "1", reason="set ROCKFRAC_PAPER_MESHES=1")
def test_paper_gmsh_sizes():
    """Paper sizes (gmsh 4.13.1, deterministic): within 2 % of 57,153 tets / 11,015 nodes (cylinder) and
    of 142,480 tets (prism); the residue is gmsh's, our defaults were calibrated to it."""
    from meshes import cylinder_mesh, prism_mesh

    cells, nodes = _global_counts(cylinder_mesh(COMM))
    assert abs(cells - 57_153) <= 0.02 * 57_153 and abs(nodes - 11_015) <= 0.02 * 11_015
    cells, _ = _global_counts(prism_mesh(COMM))
    assert abs(cells - 142_480) <= 0.02 * 142_480


PARTITION = """
import hashlib, sys
import numpy as np
from mpi4py import MPI
from meshes.box import box_mesh
from rockfrac_fx import compat
d = box_mesh(MPI.COMM_WORLD, (1.0, 1.5, 1.0), (8, 12, 8))
owned = np.sort(compat.original_cell_index(d)[: compat.owned_cells(d)])
keys = MPI.COMM_WORLD.gather(hashlib.sha1(owned.tobytes()).hexdigest(), root=0)
if MPI.COMM_WORLD.rank == 0:
    print(" ".join(keys))
"""


@pytest.mark.serial
def test_two_runs_on_two_ranks_partition_the_mesh_alike(tmp_path):
    """Three fresh 2-rank processes partition the same box alike, cell for cell on each rank: with
    threads PT-Scotch's partition changed from run to run (and with it every parallel sum at
    round-off), so compat runs it single-threaded."""
    import shutil
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[1]
    script = tmp_path / "partition.py"
    script.write_text(PARTITION)
    env = dict(os.environ, PYTHONPATH=f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    env.pop("SCOTCH_PTHREAD_NUMBER", None)
    outputs = []
    for _ in range(3):
        done = subprocess.run([shutil.which("mpirun") or "mpirun", "-n", "2", sys.executable, str(script)],
                              cwd=root, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        outputs.append(done.stdout.split())
    assert len(outputs[0]) == 2 and outputs[0][0] != outputs[0][1]
    assert outputs[1] == outputs[0] and outputs[2] == outputs[0]
