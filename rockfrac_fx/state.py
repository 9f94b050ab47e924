"""The state a scene carries from step to step: declared by each part, saved and restored whole.

Every part of a scene whose values a step changes and a later step depends on (the displacement, the
law's history, the cut cells, a bordered solver's load parameter, the solver's force scale) is
`Stateful`: `state()` returns a `State` and `restore_state(state)` puts it back. The scene lists its
parts (`Scene.stateful`); the load stepper snapshots them at the start of every step and rolls a
failed step back, and `rockfrac_fx.checkpoint` writes them to disk keyed so that any number of ranks
can read them. A part that is not listed is neither rolled back nor checkpointed, so a new one cannot
be left out without the scene saying so.

A `State` has three kinds of entries:

- ``cells``: one row per local cell (owned then ghost, the mesh's cell order), any trailing shape;
  the checkpoint keys them by original cell index;
- ``nodes``: one row per local dof block of the P1 displacement space (owned then ghost); keyed by
  input node index;
- ``values``: JSON-able numbers (and None, lists, dicts of them).

Rows must not depend on how the mesh is partitioned beyond their own cell or node: a value that
refers to local vertex order, say, is stored as input node indices instead.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


@dataclass
class State:
    """The values of one stateful part (see the module docstring for the three kinds)."""

    cells: dict[str, np.ndarray] = field(default_factory=dict)
    nodes: dict[str, np.ndarray] = field(default_factory=dict)
    values: dict[str, Any] = field(default_factory=dict)

    def copy(self) -> State:
        return State({k: np.array(v, copy=True) for k, v in self.cells.items()},
                     {k: np.array(v, copy=True) for k, v in self.nodes.items()},
                     copy.deepcopy(self.values))


class Stateful(Protocol):
    """A part of a scene with state. `key` names it uniquely within the scene (checkpoint entries are
    `key.name`). Both methods are collective; `restore_state` also refreshes what derives from the
    state (ghost values, output fields)."""

    key: str

    def state(self) -> State: ...

    def restore_state(self, state: State) -> None: ...


Snapshot = dict[str, State]


def snapshot(parts: list[Stateful]) -> Snapshot:
    """Copies of every part's state, by key."""
    return {part.key: part.state().copy() for part in parts}


def rollback(parts: list[Stateful], saved: Snapshot) -> None:
    """Restore every part from `saved` (a `snapshot` of the same parts)."""
    for part in parts:
        part.restore_state(saved[part.key])
