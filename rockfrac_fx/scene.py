"""A scene: mesh, material law, boundary conditions and the extra terms the physics needs.

The scene builds the residual F(u; v) = ∫ b σ(ε(u)) : ε(v) dx + contact/pressure terms, its
consistent tangent (and a secant operator where the law has one), the Dirichlet conditions following
the load fraction, and the step hooks (history, cutting). b is 1, or the residual bulk factor in cut
cells. It holds only what the scene asks for: no contact terms unless the element partition method is
active, no history for reversible laws.
"""

from __future__ import annotations

from typing import Protocol

import ufl
from dolfinx import fem, mesh

from rockfrac_fx import compat
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.injection import VolumeControl
from rockfrac_fx.loading import BoundaryConditions, Displacement, Fixed
from rockfrac_fx.materials.elastic import strain
from rockfrac_fx.solver import NewtonSolver, SolverOptions
from rockfrac_fx.stepping import NoHooks, StepHooks
from rockfrac_fx.validate import ParameterError, check_finite_range

# P1 strains are constant per cell: one quadrature point integrates every bulk term exactly.
CELL_QUADRATURE = {"quadrature_degree": 1}


class Law(Protocol):
    """A constitutive law bound to a mesh: UFL stress of the strain, plus its history hooks."""

    name: str

    def build(self, domain: mesh.Mesh, eps: ufl.core.expr.Expr) -> tuple[ufl.core.expr.Expr, StepHooks]:
        """(σ(ε), hooks) for the strain expression `eps` of the scene's displacement."""


class Scene:
    """Residual, tangent, boundary conditions and hooks for one quasi-static problem."""

    def __init__(
        self,
        domain: mesh.Mesh,
        law: Law,
        fixed: list[Fixed],
        driven: list[Displacement],
        solver_options: SolverOptions | None = None,
        name: str = "scene",
        epm: ElementPartition | None = None,
        injected_volume: float | None = None,
    ):
        """injected_volume: volume control [m³ of fluid at the full load] of the pressurised cracks of
        `epm`, whose pressure is then an unknown (`rockfrac_fx.injection`; the epm's total pressure
        is not used); None: the load fraction scales the prescribed displacements and the fluid
        pressure."""
        self.domain = domain
        self.name = name
        self.space = compat.vector_space(domain)
        self.u = fem.Function(self.space, name="displacement")
        self.v = ufl.TestFunction(self.space)
        self.eps = strain(self.u)
        self.sigma, law_hooks = law.build(domain, self.eps)
        self.dx = ufl.Measure("dx", domain=domain, metadata=CELL_QUADRATURE)
        self.epm = epm if epm is not None and epm.active else None
        bulk = 1 if self.epm is None else self.epm.bulk_factor()
        F = ufl.inner(bulk * self.sigma, strain(self.v)) * self.dx
        extras = []
        if self.epm is not None:
            extras.append(self.epm.residual(self.u, self.v, self.dx))
            self.epm.bind(self.eps, getattr(law_hooks, "cut_candidates", None))
            if hasattr(law_hooks, "cut_mask"):
                law_hooks.cut_mask = lambda: self.epm.cells.mask
        for extra in extras:
            F = F + extra
        self.residual = F
        self.boundary = BoundaryConditions(self.space, fixed, driven)
        J_secant = None
        if getattr(law, "secant", None) is not None:   # laws with a secant operator: robust fallback
            du = ufl.TrialFunction(self.space)
            J_secant = ufl.inner(bulk * law.secant(strain(du)), strain(self.v)) * self.dx
            for extra in extras:
                J_secant = J_secant + ufl.derivative(extra, self.u, du)
        self.solver = NewtonSolver(F, self.u, self.boundary.bcs, solver_options, prefix=f"{name}_",
                                   J_secant=J_secant)
        hooks = [law_hooks] + ([self.epm] if self.epm is not None else [])
        self.volume_control = None
        if injected_volume is not None:
            if self.epm is None or self.epm.pressure is None:
                raise ParameterError("injected_volume: volume control needs pressurised cracks "
                                     "(an element partition with a fluid pressure)")
            check_finite_range("injected_volume", injected_volume, low=0.0, low_open=True)
            volume = self.epm.opening_volume_form(self.u, self.dx)
            self.volume_control = VolumeControl(self.solver, self.epm.pressure, volume, injected_volume)
            self.solver = self.volume_control
            hooks.append(self.volume_control)
        self.hooks = CombinedHooks(hooks)
        self._reaction_forms = self.boundary.reaction_forms(F, self.v)

    def set_load(self, fraction: float) -> None:
        """Apply `fraction` of the total load (prescribed displacements and the fluid pressure, or the
        injected fluid volume)."""
        self.boundary.set_fraction(fraction)
        if self.volume_control is not None:
            self.volume_control.set_load(fraction)
        elif self.epm is not None:
            self.epm.set_load(fraction)

    def reactions(self) -> list[float]:
        """Reaction force on each driven boundary, in the order of `driven`."""
        return self.boundary.reactions(self._reaction_forms)


class CombinedHooks:
    """Several hooks acting as one: accept only if all accept; changes add up."""

    def __init__(self, hooks: list[StepHooks]):
        self.hooks = [h for h in hooks if not isinstance(h, NoHooks)]

    def accept(self) -> tuple[bool, str]:
        for h in self.hooks:
            ok, why = h.accept()
            if not ok:
                return ok, why
        return True, ""

    def commit(self) -> None:
        for h in self.hooks:
            h.commit()

    def post_step(self) -> int:
        return sum(h.post_step() for h in self.hooks)

    def restore(self) -> None:
        for h in self.hooks:
            h.restore()

    def force(self) -> int:
        return sum(h.force() for h in self.hooks)
