"""Checkpoint and restart: the state of every stateful part, keyed so that any number of ranks can read it.

    save(parts, comm, out / "checkpoint", {"step": 5, ...})   # collective
    extra = load(parts, out / "checkpoint")                     # collective; the dict back

`parts` are `rockfrac_fx.state.Stateful` (a scene's `stateful` and the load stepper): each declares
its own `State`, so this module knows no part by name and a new part is checkpointed by being listed.
Cell rows are gathered by ORIGINAL cell index, node rows (P1 dof blocks) by ORIGINAL input node index,
values go to JSON. The caller's dict (history rows, parameters with the RNG seeds) goes to state.json.

Rank 0 gathers everything into one state-NNNNNN.npz, written to a temporary name and renamed, then
replaces state.json (which names the npz) the same way, and only then deletes older npz files: a run
killed at any moment leaves a complete, consistent checkpoint (the new one or the previous one).
On load every rank reads the npz and takes the rows of its own (owned and ghost) nodes and cells.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.output import write_json_atomic
from rockfrac_fx.state import State, Stateful

STATE = "state.json"
FORMAT = 2


def _gather(comm: MPI.Comm, keys: np.ndarray, values: np.ndarray) -> np.ndarray | None:
    """Rows of every rank on rank 0, placed at their key (rows indexed 0 .. max key)."""
    count = comm.allreduce(int(keys.max()) + 1 if keys.size else 0, op=MPI.MAX)
    parts = comm.gather((keys, values), root=0)
    if comm.rank != 0:
        return None
    out = np.zeros((count, *values.shape[1:]), dtype=values.dtype)
    for k, v in parts:
        out[k] = v
    return out


class _Keys:
    """Rank-independent keys of the local rows: original cell and input node indices."""

    def __init__(self, space: fem.FunctionSpace):
        domain = space.mesh
        self.n_cells = compat.owned_cells(domain)
        self.cells = compat.original_cell_index(domain)
        self.n_nodes = space.dofmap.index_map.size_local
        self.nodes = compat.dof_input_node_index(space)


def save(parts: list[Stateful], space: fem.FunctionSpace, directory: str | os.PathLike, extra: dict,
         step: int) -> Path:
    """Write the parts' states and the JSON-able `extra` to `directory` (collective); `space` is the
    displacement space (its mesh's cells and P1 nodes key the rows). Returns the path of state.json."""
    comm = space.mesh.comm
    directory = Path(directory)
    keys = _Keys(space)
    arrays, values = {}, {}
    for part in parts:
        state = part.state()
        for name, a in state.cells.items():
            arrays[f"cell.{part.key}.{name}"] = _gather(comm, keys.cells[: keys.n_cells], a[: keys.n_cells])
        for name, a in state.nodes.items():
            arrays[f"node.{part.key}.{name}"] = _gather(comm, keys.nodes[: keys.n_nodes], a[: keys.n_nodes])
        values[part.key] = state.values
    path = directory / STATE
    if comm.rank == 0:
        directory.mkdir(parents=True, exist_ok=True)
        npz = f"state-{int(step):06d}.npz"
        tmp = directory / (npz + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, directory / npz)
        write_json_atomic(path, {"format": FORMAT, "arrays": npz, "ranks": comm.size, "step": int(step),
                                 "parts": values} | extra)
        for old in directory.glob("state-*.npz"):
            if old.name != npz:
                old.unlink()
    comm.barrier()
    return path


def read_state(directory: str | os.PathLike) -> dict:
    """The JSON part of the checkpoint in `directory`."""
    with open(Path(directory) / STATE) as f:
        state = json.load(f)
    if state.get("format") != FORMAT:
        raise ValueError(f"{directory}: checkpoint format {state.get('format')!r}, expected {FORMAT}")
    return state


def read_arrays(directory: str | os.PathLike) -> dict[str, np.ndarray]:
    """The arrays of the checkpoint in `directory`, by name (`cell.<part>.<name>`, `node.<part>.<name>`)."""
    directory = Path(directory)
    with np.load(directory / read_state(directory)["arrays"]) as data:
        return {name: data[name] for name in data.files}


def load(parts: list[Stateful], space: fem.FunctionSpace, directory: str | os.PathLike) -> dict:
    """Restore every part from `directory` (collective; any number of ranks), in the order given.
    Returns the JSON state (the caller's dict as saved, with "parts")."""
    meta = read_state(directory)
    saved = read_arrays(directory)
    keys = _Keys(space)
    for part in parts:
        cells = {name.split(".", 2)[2]: a[keys.cells] for name, a in saved.items()
                 if name.startswith(f"cell.{part.key}.")}
        nodes = {name.split(".", 2)[2]: a[keys.nodes] for name, a in saved.items()
                 if name.startswith(f"node.{part.key}.")}
        part.restore_state(State(cells, nodes, meta["parts"][part.key]))
    return meta
