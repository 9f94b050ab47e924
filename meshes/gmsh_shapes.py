"""Unstructured P1 tetrahedral meshes made with gmsh: the cylinder and the prism of the paper's damage cases.

Generation runs on rank 0 only and the mesh is distributed by `compat.model_to_mesh`. Meshes are cached
on disk by their parameters (see `meshes.cache`): a repeated call reads the cached .msh on rank 0
instead of meshing again. The first call meshes, writes the file and reads it back, so a fresh and a
cached call build the very same mesh. gmsh is initialised and finalised around each call (or, if the
caller already runs a gmsh session, a private model is added and removed), with terminal output off.

Physical groups (available with `with_tags=True`): cell tag 1 everywhere; facet tags
`CYLINDER_FACETS` / `PRISM_FACETS` on the outer boundary, for boundary conditions.

Paper sizes and our defaults (gmsh 4.13, Delaunay): cylinder H = 2 m, r = 0.5 m: paper 57,153 tets /
11,015 nodes, `size=0.0506` gives 57,181 / 11,073. Prism 0.1×0.1×0.3 m refined around the 45° disc
flaw (radius 0.02 m): paper 142,480 tets, the defaults give 143,178.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from mpi4py import MPI

from meshes import cache as _cache

if TYPE_CHECKING:
    from dolfinx.mesh import Mesh, MeshTags

__all__ = [
    "CYLINDER_FACETS",
    "PRISM_FACETS",
    "cylinder_mesh",
    "disc_distance_expression",
    "prism_mesh",
]

CYLINDER_FACETS = {"bottom": 1, "top": 2, "lateral": 3}
PRISM_FACETS = {"x0": 1, "x1": 2, "y0": 3, "y1": 4, "z0": 5, "z1": 6}
CELL_TAG = 1

CacheArg = bool | str | Path


def _f(v: float) -> str:
    """Float literal for a gmsh MathEval expression (round-trip exact, no numpy repr)."""
    return f"({float(v):.17g})"


def disc_distance_expression(center: Sequence[float], radius: float, normal: Sequence[float] | None) -> str:
    """gmsh MathEval expression of the exact distance from (x, y, z) to a flaw.

    With a `normal`: distance to the disc (center, unit normal n, radius a),
    sqrt(d_n² + max(d_p − a, 0)²) with d_n = (x−c)·n and d_p the in-plane distance from the centre.
    Without: distance to the ball of that radius around `center`, max(|x−c| − a, 0) (a point for a = 0).
    An analytic field adds no geometric entity, so the mesh does not conform to the flaw: the element
    partition method cuts the tetrahedra the flaw crosses, as in the paper.
    """
    dx, dy, dz = (f"(({c})-{_f(v)})" for c, v in zip("xyz", center, strict=True))
    r2 = f"({dx}^2+{dy}^2+{dz}^2)"
    a = _f(radius)
    if normal is None:
        return f"max(sqrt({r2})-{a},0)"
    n = np.asarray(normal, dtype=float)
    n = n / np.linalg.norm(n)
    dn = f"({dx}*{_f(n[0])}+{dy}*{_f(n[1])}+{dz}*{_f(n[2])})"
    dp = f"sqrt(abs({r2}-{dn}^2))"  # abs: r2 − dn² may round to a tiny negative number
    return f"sqrt({dn}^2+max({dp}-{a},0)^2)"


def _set_common_options(size_min: float, size_max: float) -> None:
    """Every option the generators rely on, set explicitly so an earlier session cannot leak into ours."""
    import gmsh

    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.option.setNumber("General.NumThreads", 1)  # deterministic meshes
    gmsh.option.setNumber("Mesh.Algorithm", 6)  # Frontal-Delaunay 2D
    gmsh.option.setNumber("Mesh.Algorithm3D", 1)  # Delaunay 3D
    gmsh.option.setNumber("Mesh.ElementOrder", 1)
    gmsh.option.setNumber("Mesh.MeshSizeMin", size_min)
    gmsh.option.setNumber("Mesh.MeshSizeMax", size_max)
    gmsh.option.setNumber("Mesh.MeshSizeFromCurvature", 0)
    gmsh.option.setNumber("Mesh.MshFileVersion", 4.1)
    gmsh.option.setNumber("Mesh.Binary", 1)
    gmsh.option.setNumber("Mesh.SaveAll", 0)  # only physical groups: the tets and the tagged boundary


@contextlib.contextmanager
def _gmsh_session(name: str):
    """A gmsh model of our own: initialise/finalise gmsh, or add/remove a model in the caller's session."""
    import gmsh

    own = not gmsh.isInitialized()
    if own:
        gmsh.initialize(readConfigFiles=False, interruptible=False)
    else:  # leave the caller's session as we found it: terminal setting and current model
        terminal = gmsh.option.getNumber("General.Terminal")
        previous = gmsh.model.getCurrent()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.model.add(name)
    try:
        yield gmsh
    finally:
        if own:
            gmsh.finalize()
        else:
            with contextlib.suppress(Exception):
                gmsh.model.remove()
                gmsh.model.setCurrent(previous)
            gmsh.option.setNumber("General.Terminal", terminal)


def _tag_facets_by_centre(gmsh, classify: Callable[[np.ndarray], int]) -> None:
    """Physical surface groups: each boundary surface goes to the group `classify(centre of mass)`."""
    groups: dict[int, list[int]] = {}
    for _, tag in gmsh.model.getEntities(2):
        centre = np.asarray(gmsh.model.occ.getCenterOfMass(2, tag))
        groups.setdefault(classify(centre), []).append(tag)
    for value, tags in sorted(groups.items()):
        gmsh.model.addPhysicalGroup(2, tags, value)


def _generate(
    comm: MPI.Comm, kind: str, params: dict, build: Callable[[object], None], cache: CacheArg
) -> tuple[Mesh, MeshTags, MeshTags]:
    """(mesh, cell_tags, facet_tags) from `build(gmsh)` (geometry, groups, fields) on rank 0, cached.

    Collective. Errors on rank 0 are broadcast so every rank raises instead of hanging.
    """
    from rockfrac_fx import compat

    with contextlib.ExitStack() as stack:
        error: str | None = None
        model = None
        if comm.rank == 0:
            try:
                gmsh = stack.enter_context(_gmsh_session(kind))
                tool = gmsh.__version__
                if cache is False:
                    build(gmsh)
                    gmsh.model.mesh.generate(3)
                else:
                    path = _cache.msh_path(kind, params, tool, None if cache is True else cache)
                    if not path.exists():
                        build(gmsh)
                        gmsh.model.mesh.generate(3)
                        _cache.atomic_write(path, lambda tmp: gmsh.write(str(tmp)))
                        _cache.write_params(path, kind, params, tool)
                        gmsh.model.remove()  # read back from the file: fresh and cached calls agree
                        gmsh.model.add(kind)
                    # merge into our own empty model (gmsh.open would reuse or replace whichever model
                    # is current, possibly the caller's)
                    gmsh.merge(str(path))
                model = gmsh.model
            except Exception as exc:  # re-raised on every rank below
                error = f"{type(exc).__name__}: {exc}"
        error = comm.bcast(error, root=0)
        if error is not None:
            raise RuntimeError(f"gmsh {kind} mesh generation failed on rank 0: {error}")
        return compat.model_to_mesh(model, comm, rank=0, gdim=3)


def _finish(result: tuple, with_tags: bool) -> Mesh | tuple[Mesh, MeshTags, MeshTags]:
    return result if with_tags else result[0]


def cylinder_mesh(
    comm: MPI.Comm,
    height: float = 2.0,
    radius: float = 0.5,
    size: float = 0.0506,
    cache: CacheArg = True,
    with_tags: bool = False,
) -> Mesh | tuple[Mesh, MeshTags, MeshTags]:
    """Cylinder of axis z, base at z = 0, uniform target element size `size` (metres).

    The default size reproduces the paper's cylinder (57,153 tets / 11,015 nodes; ours 57,181 / 11,073).
    `cache`: True uses the default cache directory, a path uses that directory, False neither reads nor
    writes. Returns the mesh, or (mesh, cell_tags, facet_tags) with `with_tags` (CYLINDER_FACETS).
    """
    if not (height > 0 and radius > 0 and size > 0):
        raise ValueError(f"height, radius and size must be positive, got {height}, {radius}, {size}")
    params = {"height": float(height), "radius": float(radius), "size": float(size)}

    def build(gmsh) -> None:
        gmsh.model.occ.addCylinder(0.0, 0.0, 0.0, 0.0, 0.0, height, radius)
        gmsh.model.occ.synchronize()
        _set_common_options(size, size)
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
        volumes = [tag for _, tag in gmsh.model.getEntities(3)]
        gmsh.model.addPhysicalGroup(3, volumes, CELL_TAG)
        tol = 1e-6 * height

        def classify(c: np.ndarray) -> int:
            if abs(c[2]) < tol:
                return CYLINDER_FACETS["bottom"]
            if abs(c[2] - height) < tol:
                return CYLINDER_FACETS["top"]
            return CYLINDER_FACETS["lateral"]

        _tag_facets_by_centre(gmsh, classify)

    return _finish(_generate(comm, "cylinder", params, build, cache), with_tags)


# The paper's prism flaw: a disc of radius 0.02 m at the centre, inclined 45° to the load axis z in the
# x–z plane (the paper shows the x–z section at y = 0.05 m).
_S45 = math.sqrt(0.5)


def prism_mesh(
    comm: MPI.Comm,
    lx: float = 0.1,
    ly: float = 0.1,
    lz: float = 0.3,
    size: float = 0.0049,
    refine_center: Sequence[float] | None = None,
    refine_radius: float = 0.02,
    refine_normal: Sequence[float] | None = (-_S45, 0.0, _S45),
    refine_size: float = 0.002,
    refine_width: float = 0.004,
    refine_grading: float = 0.02,
    cache: CacheArg = True,
    with_tags: bool = False,
) -> Mesh | tuple[Mesh, MeshTags, MeshTags]:
    """Box [0,lx]×[0,ly]×[0,lz] with element size `refine_size` within `refine_width` of a flaw, growing
    linearly to `size` over a further `refine_grading` (gmsh MathEval distance + Threshold fields).

    The flaw is the disc (refine_center, refine_radius, refine_normal), or with `refine_normal=None` a ball
    of radius refine_radius (a point for 0). refine_center defaults to the box centre. The defaults are the
    paper's prism with its 45° circular flaw (paper 142,480 tets; ours 143,178). Set refine_size = size
    for a uniform mesh. `cache` and `with_tags` (PRISM_FACETS) as in `cylinder_mesh`.
    """
    if min(lx, ly, lz, size, refine_size) <= 0 or refine_radius < 0 or refine_width < 0 or refine_grading < 0:
        raise ValueError("prism lengths and sizes must be positive, refinement distances non-negative")
    center = (0.5 * lx, 0.5 * ly, 0.5 * lz) if refine_center is None else tuple(map(float, refine_center))
    normal = None if refine_normal is None else tuple(map(float, refine_normal))
    if normal is not None and np.linalg.norm(normal) == 0.0:
        raise ValueError("refine_normal must be a non-zero vector (or None for a ball)")
    params = {
        "lengths": [float(lx), float(ly), float(lz)],
        "size": float(size),
        "refine_center": list(center),
        "refine_radius": float(refine_radius),
        "refine_normal": None if normal is None else list(normal),
        "refine_size": float(refine_size),
        "refine_width": float(refine_width),
        "refine_grading": float(refine_grading),
    }

    def build(gmsh) -> None:
        gmsh.model.occ.addBox(0.0, 0.0, 0.0, lx, ly, lz)
        gmsh.model.occ.synchronize()
        _set_common_options(min(size, refine_size), max(size, refine_size))
        # The field alone sets the size: no extension from boundary/point sizes.
        gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
        gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
        field = gmsh.model.mesh.field
        dist = field.add("MathEval")
        field.setString(dist, "F", disc_distance_expression(center, refine_radius, normal))
        thr = field.add("Threshold")
        field.setNumber(thr, "InField", dist)
        field.setNumber(thr, "SizeMin", refine_size)
        field.setNumber(thr, "SizeMax", size)
        field.setNumber(thr, "DistMin", refine_width)
        field.setNumber(thr, "DistMax", refine_width + max(refine_grading, 1e-12 * lz))
        field.setAsBackgroundMesh(thr)
        volumes = [tag for _, tag in gmsh.model.getEntities(3)]
        gmsh.model.addPhysicalGroup(3, volumes, CELL_TAG)
        lengths = np.array([lx, ly, lz])
        tol = 1e-6 * lengths.max()

        def classify(c: np.ndarray) -> int:
            for axis, name in enumerate("xyz"):
                if abs(c[axis]) < tol:
                    return PRISM_FACETS[f"{name}0"]
                if abs(c[axis] - lengths[axis]) < tol:
                    return PRISM_FACETS[f"{name}1"]
            raise AssertionError(f"surface centre {c} is on no box face")

        _tag_facets_by_centre(gmsh, classify)

    return _finish(_generate(comm, "prism", params, build, cache), with_tags)
