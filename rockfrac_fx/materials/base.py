"""The contract between a constitutive law and the rest of a scene.

A `Law` is configuration (parameters, a sphere rule, options); `Law.build` binds it to a mesh and the
strain of the scene's displacement and returns a `Material`: everything the scene (the stress), the
solver (a secant operator, the per-cell stress fields of the fast assembly), the load stepper (step
hooks), the element partition (cut candidates), the checkpoint (the state), the outputs (a damage
field, the parameters) and path following (the dissipation) take from the law. Parts a law does not
have are None.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import ufl
from dolfinx import fem, mesh

from rockfrac_fx.materials.cell_stress import CellStress
from rockfrac_fx.state import Stateful
from rockfrac_fx.stepping import Events, NoHooks, StepHooks

CutCandidates = Callable[[], tuple[np.ndarray, np.ndarray | None]]
"""() -> (owned local cells to cut, their unit crack normals (k, 3), or None: the element partition
uses the most tensile principal strain). Collective."""


@dataclass
class Material:
    """A law bound to a mesh (see the module docstring)."""

    stress: ufl.core.expr.Expr                      # σ(ε) [Pa]
    loading_stress: ufl.core.expr.Expr | None = None
    #   σ again, differentiated along continued loading where the history ties (None: as `stress`):
    #   the tangent path following linearises at a committed state
    hooks: StepHooks = field(default_factory=NoHooks)
    state: Stateful | None = None                   # the history a checkpoint and a rollback carry
    events: Events | None = None
    #   a staggered law whose history starts in discrete events (the damage law's onsets): the event
    #   control of its post-peak path (rockfrac_fx.stepping)
    secant: Callable[[ufl.core.expr.Expr], ufl.core.expr.Expr] | None = None
    #   secant(δε): the stress of the current history acting on δε (linear in δε), the robust fallback
    #   operator of a last-resort secant iteration
    output: fem.Function | None = None              # DG0 field written every step (VTX)
    damage: Callable[[], np.ndarray] | None = None  # damage measure in [0, 1] of every local cell
    cut_candidates: CutCandidates | None = None
    dissipation: ufl.core.expr.Expr | None = None
    #   density [J/m³] of the energy the trial state's history change dissipates (path following
    #   rejects a step whose law dissipates far more than it prescribed)
    parameters: dict = field(default_factory=dict)  # numbers for summary.json (restarts compare them)
    cell_stress: CellStress | None = None
    #   the fast assembly: `stress` (and `loading_stress`) with their tangents evaluated per cell into
    #   fields the scene's residual and tangent forms read (None: the scene assembles `stress` as a UFL
    #   form and differentiates it); the UFL `stress` stays the reference for every other form


class Law(Protocol):
    """A constitutive law, not yet bound to a mesh."""

    name: str

    def build(self, domain: mesh.Mesh, eps: ufl.core.expr.Expr,
              cut_mask: Callable[[], np.ndarray] | None = None) -> Material:
        """Bind the law to `domain` and the strain `eps` of the scene's displacement. cut_mask, where the
        scene has an element partition: () -> bool per local cell, cut or not (a cut cell's bulk is a
        residual, so its state no longer matters)."""
