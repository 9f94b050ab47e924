"""`FormMatrix` (DOLFINx's CSR assembly moved into a PETSc AIJ matrix) against its oracle, DOLFINx's own
PETSc assembly of the same form with the same Dirichlet conditions. Runs serially and on every rank."""

import dolfinx.fem.petsc
import numpy as np
import pytest
import ufl
from dolfinx import fem
from mpi4py import MPI
from petsc4py import PETSc

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.form_matrix import FormMatrix

# Serially both routes add the same element contributions to each entry in the same (cell) order: the
# matrices are equal bit for bit. On several ranks a shared row's contributions from other ranks are
# added in another order; an entry is a sum of at most ~24 cell contributions (P1 tetrahedra around an
# edge), so a reordering moves it by at most ~24 ε of the row's absolute sum: 1e-14 of the matrix's
# ∞-norm bounds it and fails for any wrong or missing entry (those are O(1) of it).
ROUND_OFF = 1e-14


def problem(comm):
    """A P1 vector space on a box, a non-symmetric bilinear form whose coefficient varies per cell (so
    rows and columns differ, and a wrong permutation shows), and conditions on two components of two
    faces (subspace conditions, as the scenes make them)."""
    domain = box_mesh(comm, (1.0, 0.8, 1.2), (6, 5, 7))
    V = compat.vector_space(domain)
    C = fem.Function(compat.dg0_space(domain, (3, 3)))
    C.interpolate(lambda x: np.vstack([np.sin((k + 1) * x[0]) + k * x[1] - x[2] for k in range(9)]))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
    a = ufl.inner(ufl.dot(C, ufl.grad(u)), ufl.grad(v)) * ufl.dx + ufl.inner(u, v) * ufl.dx
    dofs_z = compat.locate_dofs_topological(V.sub(2), 2, _facets(domain, lambda x: np.isclose(x[2], 0.0)))
    dofs_x = compat.locate_dofs_topological(V.sub(0), 2, _facets(domain, lambda x: np.isclose(x[0], 1.0)))
    bcs = [compat.dirichlet_bc(0.0, dofs_z, V.sub(2)), compat.dirichlet_bc(0.0, dofs_x, V.sub(0))]
    return a, bcs


def _facets(domain, where):
    from dolfinx import mesh

    return mesh.locate_entities_boundary(domain, 2, where)


def reference(a: fem.Form, bcs) -> PETSc.Mat:
    A = dolfinx.fem.petsc.assemble_matrix(a, bcs=bcs)
    A.assemble()
    return A


def relative_difference(A: PETSc.Mat, B: PETSc.Mat) -> float:
    D = A.copy()
    D.axpy(-1.0, B, structure=PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
    return D.norm(PETSc.NormType.INFINITY) / A.norm(PETSc.NormType.INFINITY)


def test_form_matrix_is_dolfinx_petsc_assembly_with_the_dirichlet_conditions():
    comm = MPI.COMM_WORLD
    a_ufl, bcs = problem(comm)
    a = compat.form(a_ufl)
    matrix = FormMatrix(a, bcs)
    matrix.assemble(a)
    A = reference(a, bcs)
    assert matrix.mat.getSizes() == A.getSizes() and matrix.mat.getBlockSize() == 3
    difference = relative_difference(A, matrix.mat)
    if comm.size == 1:
        assert difference == 0.0
    assert difference < ROUND_OFF
    # the constrained columns are the identity's: the matrix maps the vector that is one on the
    # constrained dofs and zero elsewhere onto itself, exactly (zeros and a one per column)
    e = matrix.mat.createVecRight()
    constrained = compat.dirichlet_dofs(bcs)
    e.array[:] = 0.0
    e.array[constrained[constrained < e.getLocalSize()]] = 1.0
    y = matrix.mat.createVecLeft()
    matrix.mat.mult(e, y)
    assert comm.allreduce(int(e.sum() > 0), op=MPI.SUM) > 0
    assert np.array_equal(y.array, e.array)


def test_an_assembly_overwrites_the_last_one():
    """A second form of the same sparsity replaces the first's values (nothing accumulates), and a
    repeated assembly gives the same matrix: the solvers assemble the tangent, the secant operator and
    the loading tangent into one FormMatrix."""
    comm = MPI.COMM_WORLD
    a_ufl, bcs = problem(comm)
    a, a3 = compat.form(a_ufl), compat.form(3.0 * a_ufl)
    matrix = FormMatrix(a, bcs)
    matrix.assemble(a)
    matrix.assemble(a3)
    assert relative_difference(reference(a3, bcs), matrix.mat) < ROUND_OFF
    matrix.assemble(a)
    matrix.assemble(a)
    assert relative_difference(reference(a, bcs), matrix.mat) < ROUND_OFF


def test_a_form_of_two_spaces_is_refused():
    domain = box_mesh(MPI.COMM_WORLD, (1.0, 1.0, 1.0), (3, 3, 3))
    V, W = compat.vector_space(domain), compat.vector_space(domain)
    a = compat.form(ufl.inner(ufl.TrialFunction(V), ufl.TestFunction(W)) * ufl.dx)
    with pytest.raises(ValueError, match="test and trial spaces must be the same"):
        FormMatrix(a, [])
