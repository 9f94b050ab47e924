"""A scene: mesh, material law, boundary conditions and the extra terms the physics needs.

The scene builds the residual F(u; v) = ∫ b σ(ε(u)) : ε(v) dx + contact/pressure terms, its
consistent tangent (and a secant operator where the law has one; where the law evaluates its stress
per cell, `Material.cell_stress`, the Newton solver's residual and tangent read those fields, and
the UFL residual serves the reactions and the path following's work terms), the Dirichlet conditions
following the load fraction, the step hooks (history, cutting) and the solvers the load stepper drives: Newton
at a prescribed load fraction, and, where displacements are driven or asked for a pressure,
dissipation control (`rockfrac_fx.path`) or, where the cracks are pressurised and a fluid volume is
injected, volume control (`rockfrac_fx.injection`). b is 1, or the residual bulk factor in cut
cells. It holds only what the scene asks for: no contact terms unless the element partition method is
active, no history for reversible laws. It implements the stepper's `Problem` (rockfrac_fx.stepping)
and lists its stateful parts (`stateful`, rockfrac_fx.state): what a step rollback and a checkpoint
carry.
"""

from __future__ import annotations

import ufl
from dolfinx import fem, mesh

from rockfrac_fx import compat
from rockfrac_fx.bordered import DisplacementLoad, PressureLoad
from rockfrac_fx.epm.method import ElementPartition, Growth
from rockfrac_fx.injection import VolumeControl
from rockfrac_fx.loading import BoundaryConditions, Displacement, Fixed
from rockfrac_fx.materials.base import Law
from rockfrac_fx.materials.elastic import strain
from rockfrac_fx.path import DissipationControl
from rockfrac_fx.solver import NewtonSolver, Solver, SolverOptions, TangentForm
from rockfrac_fx.state import State, Stateful
from rockfrac_fx.stepping import Events, PathControl, StepHooks
from rockfrac_fx.validate import ParameterError, check_finite_range

# P1 strains are constant per cell: one quadrature point integrates every bulk term exactly.
CELL_QUADRATURE = {"quadrature_degree": 1}


class Scene:
    """Residual, tangent, boundary conditions, hooks and solvers for one quasi-static problem."""

    key = "scene"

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
        pressure_path: bool = False,
    ):
        """injected_volume: volume control [m³ of fluid at the full load] of the pressurised cracks of
        `epm`, whose pressure is then an unknown (`rockfrac_fx.injection`; the epm's total pressure
        is not used); None: the load fraction scales the prescribed displacements and the fluid
        pressure. pressure_path: dissipation control of the fluid pressure (`path`, with the work pair
        (p, V); a scene with a pressure and no driven displacement; the stepper decides when it is
        used). A scene with driven displacements always has its path (the work pair (R, λ))."""
        self.domain = domain
        self.name = name
        self.fraction = 0.0
        self.space = compat.vector_space(domain)
        self.u = fem.Function(self.space, name="displacement")
        self.v = ufl.TestFunction(self.space)
        self.eps = strain(self.u)
        self.epm = epm if epm is not None and epm.active else None
        cells = self.epm.cells if self.epm is not None else None
        self.law = law
        cut_mask = (lambda: cells.mask) if cells is not None else None
        self.material = law.build(domain, self.eps, cut_mask=cut_mask)
        self.dx = ufl.Measure("dx", domain=domain, metadata=CELL_QUADRATURE)
        bulk = 1 if self.epm is None else self.epm.bulk_factor()
        F = ufl.inner(bulk * self.material.stress, strain(self.v)) * self.dx
        extras = [self.epm.residual(self.u, self.v, self.dx)] if self.epm is not None else []
        for extra in extras:
            F = F + extra
        self.residual = F
        self.boundary = BoundaryConditions(self.space, fixed, driven)
        du = ufl.TrialFunction(self.space)
        extra_tangents = [ufl.derivative(extra, self.u, du) for extra in extras]
        J_secant = None
        if self.material.secant is not None:      # laws with a secant operator: robust fallback
            J_secant = ufl.inner(bulk * self.material.secant(strain(du)), strain(self.v)) * self.dx
            J_secant = sum(extra_tangents, J_secant)
        cell = self.material.cell_stress
        F_newton, J = F, None                     # the form path: J = ufl.derivative(F)
        if cell is not None:                      # the fast path: the bulk terms read per-cell fields
            F_newton = sum(extras, bulk * cell.virtual_work(strain(self.v)) * self.dx)
            J = sum(extra_tangents, bulk * cell.tangent_work(strain(du), strain(self.v)) * self.dx)
        self.newton = NewtonSolver(F_newton, self.u, self.boundary.bcs, solver_options, prefix=f"{name}_",
                                   J=J, J_secant=J_secant, fields=cell)
        self.solver: Solver = self.newton
        hooks: list[StepHooks] = [self.material.hooks]
        if self.epm is not None and self.epm.grow and self.material.cut_candidates is not None:
            hooks.append(Growth(self.epm, self.eps, self.material.cut_candidates))
        self.volume_control: VolumeControl | None = None
        if injected_volume is not None:
            if self.epm is None or self.epm.pressure is None:
                raise ParameterError("injected_volume: volume control needs pressurised cracks "
                                     "(an element partition with a fluid pressure)")
            check_finite_range("injected_volume", injected_volume, low=0.0, low_open=True)
            volume = self.epm.opening_volume_form(self.u, self.dx)
            self.volume_control = VolumeControl(self.newton, self.epm.pressure, volume, injected_volume)
            self.solver = self.volume_control
            hooks.append(self.volume_control)
        # the load solver's unknowns are u alone (volume control adds the pressure, not extrapolated)
        self.predictable = self.volume_control is None
        if pressure_path and (driven or injected_volume is not None or self.epm is None
                              or self.epm.pressure is None):
            raise ParameterError("pressure_path: dissipation control of the pressure needs pressurised "
                                 "cracks, no driven displacement and no volume control")
        self.path: PathControl | None = None
        if driven or pressure_path:
            if pressure_path:
                volume = self.epm.opening_volume_form(self.u, self.dx)
                load, unit = PressureLoad(self.newton, self.epm.pressure, volume), self.epm.total_pressure
            else:
                load, unit = DisplacementLoad(self.newton, self.boundary, F, self.v), 1.0
            law_dissipation = tangent = None
            if self.material.dissipation is not None:
                law_dissipation = compat.form(bulk * self.material.dissipation * self.dx)
            if cell is not None and cell.loading_tangent is not None:
                loading = bulk * cell.tangent_work(strain(du), strain(self.v), loading=True) * self.dx
                tangent = TangentForm(sum(extra_tangents, loading), cell.update_loading_tangent)
            elif self.material.loading_stress is not None:
                loading = ufl.inner(bulk * self.material.loading_stress, strain(self.v)) * self.dx
                tangent = TangentForm(ufl.derivative(sum(extras, loading), self.u, du))
            self.path = DissipationControl(self.newton, load, F, self.v, law_dissipation, tangent, unit)
        self.events: Events | None = self.material.events if self.path is not None else None
        self.hooks = CombinedHooks(hooks)
        self.stateful: list[Stateful] = [self, self.newton]
        self.stateful += [part for part in (self.material.state, cells, self.volume_control)
                          if part is not None]
        self._reaction_forms = self.boundary.reaction_forms(F, self.v)
        pressurised = self.path is None and self.epm is not None and self.epm.pressure is not None
        self._volume_form = None
        if pressurised:
            self._volume_form = compat.form(self.epm.opening_volume_form(self.u, self.dx))

    # Stateful: the displacement and the load fraction ------------------------------------------------
    def state(self) -> State:
        bs = self.space.dofmap.index_map_bs
        return State(nodes={"u": self.u.x.array.reshape(-1, bs)}, values={"fraction": self.load_fraction()})

    def restore_state(self, state: State) -> None:
        self.u.x.array[:] = state.nodes["u"].reshape(-1)
        self.u.x.scatter_forward()
        self.set_load(float(state.values["fraction"]))

    # Problem (rockfrac_fx.stepping) -------------------------------------------------------------------
    def set_load(self, fraction: float) -> None:
        """Apply `fraction` of the total load (prescribed displacements and the fluid pressure, or the
        injected fluid volume)."""
        self.fraction = fraction
        self.boundary.set_fraction(fraction)
        if self.volume_control is not None:
            self.volume_control.set_load(fraction)
        elif self.epm is not None:
            self.epm.set_load(fraction)

    def load_fraction(self) -> float:
        """The load fraction of the current state (under dissipation control an unknown of the solve)."""
        if self.path is not None:
            self.fraction = self.path.fraction()
        return self.fraction

    def work(self) -> tuple[float, float] | None:
        """The work-conjugate pair of the load at the current state: (R, λ) with R the reaction
        conjugate to the load fraction where displacements are driven; (p, V) with V the pressurised
        opening volume where a fluid pressure is; None otherwise."""
        if self.path is not None:
            return self.path.work()
        if self._volume_form is not None:
            return float(self.epm.pressure.value), compat.assemble_scalar(self._volume_form, self.domain.comm)
        return None

    @property
    def total_load(self) -> float:
        """The load at fraction 1: the first driven displacement [m], else the injected fluid volume
        [m³] under volume control, else the fluid pressure [Pa] (0 for a scene with none)."""
        if self.boundary.driven:
            return self.boundary.driven[0].total
        if self.volume_control is not None:
            return self.volume_control.total_volume
        if self.epm is not None and self.epm.total_pressure is not None:
            return self.epm.total_pressure
        return 0.0

    def reactions(self) -> list[float]:
        """Reaction force on each driven boundary, in the order of `driven`."""
        return self.boundary.reactions(self._reaction_forms)


class CombinedHooks:
    """Several hooks acting as one: accept only if all accept; changes add up."""

    def __init__(self, hooks: list[StepHooks]):
        self.hooks = hooks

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

    def force(self) -> int:
        return sum(h.force() for h in self.hooks)
