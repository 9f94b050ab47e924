"""A PETSc AIJ matrix of bilinear forms, assembled through DOLFINx's own CSR matrix.

DOLFINx's PETSc assembly hands every element matrix to PETSc (`MatSetValuesLocal`): for a P1 vector
field on tetrahedra that is 144 values in 12 rows per cell, each row searched for its 12 columns, and on
this machine the insertion costs about twice the element kernel (docs/vmib_assembly.md). DOLFINx's
native `la.MatrixCSR` adds element matrices into its blocked CSR storage far faster. `FormMatrix`
assembles there, then moves the values into a PETSc AIJ matrix of the same sparsity, which the Krylov
and direct solvers use (GAMG takes AIJ only):

1. the element matrices are added into the CSR matrix (no Dirichlet conditions), and the ghost rows'
   sums are sent to their owners (`scatter_reverse`);
2. the owned rows' blocked values are permuted, once per assembly, into the scalar CSR order of the
   PETSc matrix (the permutation is built once);
3. the rows and columns of the constrained dofs are zeroed and their diagonal set to one: the matrix
   DOLFINx's own assembly with those conditions gives (it skips what this zeroes);
4. the values go into the PETSc matrix row by row (`MatSetValuesCSR`, owned rows only, so its assembly
   sends nothing).

Serially the matrix is DOLFINx's PETSc assembly bit for bit (the same sums in the same order); on
several ranks the ghost rows' sums are added in another order, so it agrees to round-off
(tests/test_form_matrix.py). Every form assembled into one FormMatrix must have the sparsity of the
form it was built with (the same spaces and cell integrals): the CSR matrix refuses an entry outside
it ("Entry not in sparsity").

The matrix is derived from the state at each assembly: it carries no state of its own.
"""

from __future__ import annotations

import numpy as np
from dolfinx import fem, la
from petsc4py import PETSc

from rockfrac_fx import compat


class FormMatrix:
    """`mat`, a PETSc AIJ matrix with the sparsity of the square bilinear form `a`, and `assemble`,
    which fills it from a form of that sparsity with the Dirichlet rows and columns of `bcs` (fixed for
    the matrix's life) the identity."""

    def __init__(self, a: fem.Form, bcs: list[fem.DirichletBC]):
        space = a.function_spaces[0]
        if a.function_spaces[1] is not space:
            raise ValueError("FormMatrix: the form's test and trial spaces must be the same")
        self.csr = fem.create_matrix(a)
        rows, cols = self.csr.index_map(0), self.csr.index_map(1)
        bs = self.csr.block_size[0]
        owned = rows.size_local
        indptr = np.asarray(self.csr.indptr[: owned + 1], dtype=np.int64)
        blocks = int(indptr[-1])                       # the owned rows' blocks; the ghost rows' follow
        counts = np.diff(indptr)                       # blocks per block row
        row = np.repeat(np.arange(owned, dtype=np.int64), counts)
        k = np.arange(blocks, dtype=np.int64) - indptr[row]            # a block's place in its row
        col = np.asarray(self.csr.indices[:blocks], dtype=np.int64)    # local block columns
        p = np.arange(bs, dtype=np.int64)[None, :, None]               # component of the row
        q = np.arange(bs, dtype=np.int64)[None, None, :]               # component of the column
        b = np.arange(blocks, dtype=np.int64)[:, None, None]
        # scalar row bs i + p holds the row's blocks in order, bs columns each
        position = (bs * bs * indptr[row][:, None, None] + p * (counts[row] * bs)[:, None, None]
                    + k[:, None, None] * bs + q).ravel()
        size = blocks * bs * bs
        self._order = np.empty(size, dtype=np.int64)   # PETSc CSR position -> CSR data index
        self._order[position] = (b * bs * bs + p * bs + q).ravel()
        scalar_row = np.empty(size, dtype=np.int64)
        scalar_row[position] = (bs * row[:, None, None] + p + 0 * q).ravel()
        local_col = np.empty(size, dtype=np.int64)
        local_col[position] = (bs * col[:, None, None] + q + 0 * p).ravel()
        global_block = cols.local_to_global(col.astype(np.int32)).astype(np.int64)
        global_col = np.empty(size, dtype=np.int64)
        global_col[position] = (bs * global_block[:, None, None] + q + 0 * p).ravel()
        self._indptr = np.zeros(owned * bs + 1, dtype=PETSc.IntType)
        self._indptr[1:] = np.cumsum(np.repeat(counts * bs, bs))
        self._indices = global_col.astype(PETSc.IntType)
        self._values = np.empty(size, dtype=PETSc.ScalarType)

        marks = la.vector(cols, bs)                    # 1 on every constrained column, ghosts included
        marks.array[:] = 0.0
        marks.array[compat.dirichlet_dofs(bcs)] = 1.0
        marks.scatter_reverse(la.InsertMode.add)       # any rank's mark reaches the owner ...
        marks.scatter_forward()                        # ... and back to every ghost
        constrained = marks.array[: owned * bs] > 0.0
        hit = constrained[scalar_row] | (marks.array[local_col] > 0.0)
        self._zeroed = np.flatnonzero(hit)
        self._unit = np.flatnonzero(constrained[scalar_row] & (local_col == scalar_row))

        comm = space.mesh.comm
        n = owned * bs
        self.mat = PETSc.Mat().createAIJ(((n, PETSc.DETERMINE), (cols.size_local * bs, PETSc.DETERMINE)),
                                         bsize=bs, comm=comm)
        self.mat.setPreallocationCSR((self._indptr, self._indices))
        self.mat.setOption(PETSc.Mat.Option.NEW_NONZERO_LOCATION_ERR, True)
        self.mat.setOption(PETSc.Mat.Option.NO_OFF_PROC_ENTRIES, True)

    def assemble(self, a: fem.Form) -> None:
        """`a` (of the sparsity this matrix was built with) into `mat`, the Dirichlet rows and columns
        the identity. Collective."""
        self.csr.data[:] = 0.0
        fem.assemble_matrix(self.csr, a)
        self.csr.scatter_reverse()
        np.take(self.csr.data, self._order, out=self._values)
        self._values[self._zeroed] = 0.0
        self._values[self._unit] = 1.0
        self.mat.setValuesCSR(self._indptr, self._indices, self._values, addv=PETSc.InsertMode.INSERT_VALUES)
        self.mat.assemble()

    def destroy(self) -> None:
        self.mat.destroy()
