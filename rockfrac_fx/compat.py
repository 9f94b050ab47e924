"""Every DOLFINx-version-specific call of rockfrac_fx, in one place.

Targets DOLFINx 0.9 (Debian 13). Where 0.10 differs the comment says how, so an upgrade edits only
this module.
"""

from __future__ import annotations

import os

import basix.ufl
import dolfinx
import dolfinx.fem.petsc
import numpy as np
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI
from petsc4py import PETSc

DOLFINX_VERSION = dolfinx.__version__


def vector_space(domain: mesh.Mesh, degree: int = 1) -> fem.FunctionSpace:
    """Continuous Lagrange space for a displacement field (value shape (gdim,))."""
    return fem.functionspace(domain, ("Lagrange", degree, (domain.geometry.dim,)))


def dg0_space(domain: mesh.Mesh, shape: tuple[int, ...] = ()) -> fem.FunctionSpace:
    """Piecewise-constant space (one value, or `shape` values, per cell).

    rockfrac_fx indexes DG0 arrays by local cell index (block i belongs to cell i); DOLFINx 0.9 numbers
    DG0 dofs that way, and this checks it so a version that does not fails loudly here."""
    space = fem.functionspace(domain, ("DG", 0, shape) if shape else ("DG", 0))
    dofs = space.dofmap.list
    if dofs.shape[1] != 1 or not np.array_equal(dofs[:, 0], np.arange(dofs.shape[0])):
        raise RuntimeError("DG0 dofs are not numbered like the cells: compat.dg0_space needs a mapping")
    return space


def interpolation_points(space: fem.FunctionSpace) -> np.ndarray:
    """Reference points to evaluate an Expression at for interpolation into `space`."""
    return space.element.interpolation_points()  # 0.10: property, no call


def expression(expr: ufl.core.expr.Expr, space: fem.FunctionSpace) -> fem.Expression:
    """Compiled expression evaluated at the interpolation points of `space`."""
    return fem.Expression(expr, interpolation_points(space))


def evaluate_cellwise(expr: fem.Expression, f: fem.Function, cells: np.ndarray | None = None) -> None:
    """f = expr on the local `cells` (None: all, ghosts included) for a DG0 f of `dg0_space` (its dofs
    numbered like the cells) and an Expression of f's value shape at one point: the values go straight
    into f's array, without the interpolation machinery of Function.interpolate (which 0.9 runs even for
    DG0: a copy, a transpose and an identity interpolation per cell)."""
    domain = f.function_space.mesh
    tdim = domain.topology.dim
    imap = domain.topology.index_map(tdim)
    values = f.x.array.reshape(imap.size_local + imap.num_ghosts, -1)
    if cells is None:
        expr.eval(domain, np.arange(values.shape[0], dtype=np.int32), values)
    elif len(cells):
        values[cells] = expr.eval(domain, cells)


def form(expr: ufl.Form) -> fem.Form:
    return fem.form(expr)


def create_vector(L: fem.Form) -> PETSc.Vec:
    return dolfinx.fem.petsc.create_vector(L)  # 0.10: takes the function space


def assemble_residual(
    b: PETSc.Vec, L: fem.Form, a: fem.Form, bcs: list[fem.DirichletBC], x: PETSc.Vec
) -> None:
    """Assemble the Newton residual F(x) into b with the Dirichlet rows equal to x - g (scaled -1)."""
    with b.localForm() as b_local:
        b_local.set(0.0)
    dolfinx.fem.petsc.assemble_vector(b, L)
    dolfinx.fem.petsc.apply_lifting(b, [a], bcs=[bcs], x0=[x], alpha=-1.0)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(b, bcs, x, -1.0)


def assemble_vector(b: PETSc.Vec, L: fem.Form) -> None:
    """Add the assembled linear form `L` into b (ghost contributions summed to their owners)."""
    dolfinx.fem.petsc.assemble_vector(b, L)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


def lift(b: PETSc.Vec, a: fem.Form, bcs: list[fem.DirichletBC]) -> None:
    """b −= A g: the lifting of the Dirichlet values g of `bcs` by the bilinear form `a` (only the cells
    with a constrained dof are integrated); ghost contributions summed to their owners."""
    dolfinx.fem.petsc.apply_lifting(b, [a], bcs=[bcs])
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


def cell_tags(domain: mesh.Mesh, cells: np.ndarray, value: int = 1) -> mesh.MeshTags:
    """MeshTags marking the given local cells with `value`."""
    cells = np.unique(np.asarray(cells, dtype=np.int32))
    return mesh.meshtags(domain, domain.topology.dim, cells, np.full(len(cells), value, dtype=np.int32))


def restrict_to_cells(form: ufl.Form, tags: mesh.MeshTags, value: int = 1) -> ufl.Form:
    """The cell integrals of `form` over the cells tagged `value` only (the same integrands)."""
    return ufl.Form([itg.reconstruct(subdomain_id=value, subdomain_data=tags) for itg in form.integrals()])


def zero_dirichlet_rows(b: PETSc.Vec, bcs: list[fem.DirichletBC]) -> None:
    """Set the Dirichlet entries of b to zero."""
    dolfinx.fem.petsc.set_bc(b, bcs, None, 0.0)


def assemble_scalar(M: fem.Form, comm: MPI.Comm) -> float:
    """Global value of an assembled scalar form (summed over ranks)."""
    return comm.allreduce(fem.assemble_scalar(M), op=MPI.SUM)


def petsc_vec(u: fem.Function) -> PETSc.Vec:
    return u.x.petsc_vec


def dirichlet_bc(value, dofs: np.ndarray, space: fem.FunctionSpace | None = None) -> fem.DirichletBC:
    """Dirichlet condition on `dofs`: a Function, or a Constant/array on a (sub)space."""
    if space is None:
        return fem.dirichletbc(value, dofs)
    return fem.dirichletbc(value, dofs, space)


def locate_dofs_topological(space, dim: int, entities: np.ndarray) -> np.ndarray:
    return fem.locate_dofs_topological(space, dim, entities)


def owned_cells(domain: mesh.Mesh) -> int:
    """Number of cells this rank owns (ghosts excluded)."""
    return domain.topology.index_map(domain.topology.dim).size_local


def original_cell_index(domain: mesh.Mesh) -> np.ndarray:
    """Input (original) index of every local cell, owned then ghost: rank-independent cell keys."""
    return np.asarray(domain.topology.original_cell_index, dtype=np.int64)


def cell_vertex_coordinates(domain: mesh.Mesh) -> np.ndarray:
    """(num_local_cells, 4, 3) coordinates of each tetrahedron's vertices (P1 geometry)."""
    x = domain.geometry.x
    dofmap = domain.geometry.dofmap
    return x[dofmap]


def deterministic_partitioning() -> None:
    """Make the mesh partitioner (PT-Scotch) single-threaded unless the user chose otherwise. With
    threads its partition changes from run to run, and with it the order of every parallel sum: two
    runs on the same ranks would agree only to round-off, which a Newton iteration count or a cut
    decision can turn into different steps. Single-threaded it is the same every run."""
    os.environ.setdefault("SCOTCH_PTHREAD_NUMBER", "1")


def create_mesh(comm: MPI.Comm, cells: np.ndarray, points: np.ndarray) -> mesh.Mesh:
    """Distributed P1 tetrahedral mesh from global arrays given on rank 0 (other ranks may pass empty),
    partitioned deterministically."""
    deterministic_partitioning()
    element = basix.ufl.element("Lagrange", "tetrahedron", 1, shape=(3,))
    domain = ufl.Mesh(element)
    return mesh.create_mesh(comm, cells, points, domain)


def model_to_mesh(model, comm: MPI.Comm, rank: int = 0, gdim: int = 3):
    """(mesh, cell_tags, facet_tags) from a gmsh model on `rank`."""
    from dolfinx.io import gmshio  # 0.10: dolfinx.io.gmsh, returns a MeshData

    deterministic_partitioning()
    domain, cell_tags, facet_tags = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    return domain, cell_tags, facet_tags


def vtx_writer(comm: MPI.Comm, filename: str, functions: list[fem.Function]):
    """ADIOS2 VTX writer for a P1/DG0 time series (ParaView opens the .bp directory)."""
    from dolfinx.io import VTXWriter

    return VTXWriter(comm, filename, functions, engine="BP4")


def rigid_body_modes(space: fem.FunctionSpace) -> PETSc.NullSpace:
    """The six rigid-body modes of a 3D P1 vector space, orthonormalised: GAMG's near-nullspace."""
    from dolfinx import la

    index_map, bs = space.dofmap.index_map, space.dofmap.index_map_bs
    basis = [la.vector(index_map, bs=bs, dtype=PETSc.ScalarType) for _ in range(6)]
    b = [v.array for v in basis]
    dofs = [space.sub(i).dofmap.list.flatten() for i in range(3)]
    for i in range(3):
        b[i][dofs[i]] = 1.0
    x = space.tabulate_dof_coordinates()
    nodes = space.dofmap.list.flatten()
    x0, x1, x2 = x[nodes, 0], x[nodes, 1], x[nodes, 2]
    b[3][dofs[0]], b[3][dofs[1]] = -x1, x0
    b[4][dofs[0]], b[4][dofs[2]] = x2, -x0
    b[5][dofs[2]], b[5][dofs[1]] = x1, -x2
    la.orthonormalize(basis)
    n_owned = bs * index_map.size_local
    vecs = []
    for v in b:  # copy: the PETSc vectors must not borrow memory of the temporary DOLFINx vectors
        vec = PETSc.Vec().createMPI((n_owned, PETSc.DETERMINE), bsize=bs, comm=space.mesh.comm)
        vec.array[:] = v[:n_owned]
        vecs.append(vec)
    return PETSc.NullSpace().create(vectors=vecs)


def dirichlet_dofs(bcs: list[fem.DirichletBC]) -> np.ndarray:
    """Local indices (owned and ghost, unrolled) of every dof constrained by `bcs`."""
    parts = [bc.dof_indices()[0] for bc in bcs]
    return np.unique(np.concatenate(parts)) if parts else np.zeros(0, dtype=np.int32)


def set_dirichlet_values(x: PETSc.Vec, bcs: list[fem.DirichletBC]) -> None:
    """x = g on the Dirichlet dofs (owned entries)."""
    dolfinx.fem.petsc.set_bc(x, bcs)


def cell_dofs(space: fem.FunctionSpace) -> tuple[np.ndarray, int]:
    """(dof blocks of every local cell, owned then ghost: shape (num_cells, dofs per cell), block size)."""
    return space.dofmap.list, space.dofmap.index_map_bs


def form_with_jit_options(expr: ufl.Form, jit_options: dict | None = None) -> fem.Form:
    """`form` with explicit JIT options, e.g. {"cache_dir": DIR} to time a cold-cache compile (bench/)."""
    return fem.form(expr, jit_options=jit_options)


def vertex_space(domain: mesh.Mesh) -> fem.FunctionSpace:
    """Scalar P1 space: one value per vertex, shared across ranks."""
    return fem.functionspace(domain, ("Lagrange", 1))


def accumulate_ghosts(f: fem.Function) -> None:
    """Sum ghost contributions into their owners, then send the owners' values back to the ghosts."""
    from dolfinx import la

    f.x.scatter_reverse(la.InsertMode.add)
    f.x.scatter_forward()


def cell_input_vertices(domain: mesh.Mesh) -> np.ndarray:
    """(num_local_cells, 4) original (input) node index of each cell's vertices, in local vertex order."""
    input_nodes = np.asarray(domain.geometry.input_global_indices, dtype=np.int64)
    return input_nodes[domain.geometry.dofmap]


def dof_input_node_index(space: fem.FunctionSpace) -> np.ndarray:
    """Original (input) node index of every local dof block (owned then ghost) of a P1 space on a P1 mesh:
    rank-independent keys. The cell dofmaps of the space and of the geometry list a cell's vertices in
    the same order."""
    imap = space.dofmap.index_map
    keys = np.full(imap.size_local + imap.num_ghosts, -1, dtype=np.int64)
    keys[space.dofmap.list.ravel()] = cell_input_vertices(space.mesh).ravel()
    return keys
