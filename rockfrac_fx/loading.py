"""Boundary conditions of a scene: supports and displacement control driven by the load fraction.

Places are box faces (`Face("zmax")`, found from the mesh's bounding box) or single mesh nodes
(`Point((x, y, z))`, the nearest vertex). A `Displacement` prescribes one component to
`fraction * total`; its reaction force is measured by virtual work with an indicator field, which
equals the sum of the nodal reactions exactly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem, mesh
from mpi4py import MPI
from petsc4py import PETSc

from rockfrac_fx import compat
from rockfrac_fx.validate import ParameterError, check_choice

FACES = ("xmin", "xmax", "ymin", "ymax", "zmin", "zmax")


@dataclass(frozen=True)
class Face:
    """A plane face of the domain's bounding box, e.g. Face("zmax")."""

    name: str

    def __post_init__(self):
        check_choice("face", self.name, FACES)

    def locate(self, domain: mesh.Mesh) -> np.ndarray:
        """Local vertex-based facet indices on this face."""
        axis = "xyz".index(self.name[0])
        lo, hi = bounding_box(domain)
        value = lo[axis] if self.name.endswith("min") else hi[axis]
        tol = 1e-9 * float(np.linalg.norm(hi - lo))
        fdim = domain.topology.dim - 1
        return mesh.locate_entities_boundary(domain, fdim, lambda p: np.abs(p[axis] - value) < tol)

    def dofs(self, space: fem.FunctionSpace, component: int) -> np.ndarray:
        fdim = space.mesh.topology.dim - 1
        return compat.locate_dofs_topological(space.sub(component), fdim, self.locate(space.mesh))


@dataclass(frozen=True)
class Point:
    """The mesh vertex nearest to `xyz` (searched globally; used to pin rigid-body motion)."""

    xyz: tuple[float, float, float]

    def dofs(self, space: fem.FunctionSpace, component: int) -> np.ndarray:
        domain = space.mesh
        x = domain.geometry.x
        d = np.linalg.norm(x - np.asarray(self.xyz), axis=1) if x.size else np.array([np.inf])
        best = domain.comm.allreduce(float(d.min()), op=MPI.MIN)
        tol = 1e-9 * _diameter(domain) + best
        sub = space.sub(component)
        collapsed, _ = sub.collapse()
        dofs = fem.locate_dofs_geometrical(
            (sub, collapsed), lambda p: np.linalg.norm(p.T - np.asarray(self.xyz), axis=1) <= tol)
        return dofs[0]


def bounding_box(domain: mesh.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """Global (min corner, max corner) of the mesh nodes."""
    x = domain.geometry.x
    lo = x.min(axis=0) if x.size else np.full(3, np.inf)
    hi = x.max(axis=0) if x.size else np.full(3, -np.inf)
    glo, ghi = np.empty(3), np.empty(3)
    domain.comm.Allreduce(lo, glo, op=MPI.MIN)
    domain.comm.Allreduce(hi, ghi, op=MPI.MAX)
    return glo, ghi


def _diameter(domain: mesh.Mesh) -> float:
    lo, hi = bounding_box(domain)
    return float(np.linalg.norm(hi - lo))


@dataclass(frozen=True)
class Fixed:
    """Zero displacement of the given components at a place."""

    where: Face | Point
    components: tuple[int, ...] = (0, 1, 2)


@dataclass(frozen=True)
class Displacement:
    """Component `component` at `where` moves by `fraction * total` (displacement control)."""

    where: Face
    component: int
    total: float


class BoundaryConditions:
    """The Dirichlet conditions of a scene, with the prescribed values following the load fraction."""

    def __init__(self, space: fem.FunctionSpace, fixed: list[Fixed], driven: list[Displacement]):
        for f in fixed:
            for c in f.components:
                if c not in (0, 1, 2):
                    raise ParameterError(f"components = {f.components!r}: each must be 0, 1 or 2")
        for d in driven:
            if d.component not in (0, 1, 2):
                raise ParameterError(f"component = {d.component!r}: must be 0, 1 or 2")
        self.space = space
        self.driven = driven
        self.fraction = 0.0
        zero = fem.Constant(space.mesh, PETSc.ScalarType(0.0))
        self.bcs: list[fem.DirichletBC] = []
        for f in fixed:
            for c in f.components:
                self.bcs.append(compat.dirichlet_bc(zero, f.where.dofs(space, c), space.sub(c)))
        self.values = [fem.Constant(space.mesh, PETSc.ScalarType(0.0)) for _ in driven]
        self._dofs = [d.where.dofs(space, d.component) for d in driven]
        self._indicators = [self._indicator([dofs]) for dofs in self._dofs]
        # the driven displacements at load fraction 1: ∂u/∂λ on the Dirichlet rows (bordered solvers)
        self.pattern_bcs = [compat.dirichlet_bc(fem.Constant(space.mesh, PETSc.ScalarType(d.total)), dofs,
                                                space.sub(d.component))
                            for d, dofs in zip(driven, self._dofs, strict=True)]
        for d, value, dofs in zip(driven, self.values, self._dofs, strict=True):
            self.bcs.append(compat.dirichlet_bc(value, dofs, space.sub(d.component)))

    def _indicator(self, dofs: list[np.ndarray], values: list[float] | None = None) -> fem.Function:
        """values[i] (default 1) on the (unrolled) dofs[i], 0 elsewhere: a virtual displacement."""
        w = fem.Function(self.space)
        for i, d in enumerate(dofs):
            w.x.array[d] = 1.0 if values is None else values[i]
        w.x.scatter_forward()
        return w

    def pattern(self, unit: bool = False) -> fem.Function:
        """The prescribed displacement at load fraction 1 on the driven dofs, 0 elsewhere (unit: 1 on
        them): ŵ, with the reaction conjugate to the load fraction R = F(u; ŵ)."""
        return self._indicator(self._dofs, None if unit else [d.total for d in self.driven])

    def driven_cells(self) -> mesh.MeshTags:
        """Tags (value 1) of the owned cells with a driven dof: where ŵ does not vanish."""
        dofs, bs = compat.cell_dofs(self.space)
        marked = self.pattern(unit=True).x.array.reshape(-1, bs).any(axis=1)
        owned = compat.owned_cells(self.space.mesh)
        return compat.cell_tags(self.space.mesh, np.flatnonzero(marked[dofs[:owned]].any(axis=1)))

    def set_fraction(self, fraction: float) -> None:
        self.fraction = fraction
        for d, value in zip(self.driven, self.values, strict=True):
            value.value = fraction * d.total

    def reaction_forms(self, residual: ufl.Form, test: ufl.Argument) -> list[fem.Form]:
        """Compiled forms of the reaction on each driven place (compile once, assemble every step),
        integrated over the cells with a driven dof only (the indicator vanishes elsewhere)."""
        if not self.driven:
            return []
        near = compat.restrict_to_cells(residual, self.driven_cells())
        return [compat.form(ufl.replace(near, {test: w})) for w in self._indicators]

    def reactions(self, forms: list[fem.Form]) -> list[float]:
        """Reaction force on each driven place: the residual's virtual work on its indicator field."""
        return [compat.assemble_scalar(f, self.space.mesh.comm) for f in forms]
