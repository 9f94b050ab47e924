"""Checkpoint and restart: the full state of a scene, keyed so that any number of ranks can read it.

    save(scene, out / "checkpoint", {"step": 5, "fraction": 0.5, ...})   # collective
    state = load(scene, out / "checkpoint")                               # collective; the dict back

What is saved: the displacement (one row per ORIGINAL input node, from the P1 dof ↔ geometry node
relation), every DG0 state field (bond history κ_max or damage D, the cut-cell fields cut, pressurised,
weight, normal, gap; one row per ORIGINAL cell index), the per-cell damage mode, and the owned cut cells
of the element partition (normal, side_b, kind, polygon, area, gap_vector keyed by original cell index,
with the input nodes of each cell's vertices so that side_b follows a different local vertex order).
The caller's dict (step, load fraction, next increment, history rows, parameters with the RNG seeds)
goes to state.json, together with the solver's force scale (its absolute Newton tolerance) and, under
volume control, the fluid pressure (an unknown there), the first step's injection compliance and the
mechanism flag.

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
from rockfrac_fx.epm.partition import Partition, merge
from rockfrac_fx.output import write_json_atomic

STATE = "state.json"
FORMAT = 1
PARTITION_FIELDS = ("normal", "side_b", "kind", "polygon", "area", "gap_vector")


def _cell_fields(scene) -> dict[str, fem.Function]:
    """DG0 state fields of the scene: the law's history and the cut-cell fields."""
    fields = {}
    for hooks in scene.hooks.hooks:
        law = getattr(hooks, "law", None)
        for attr in ("kappa_max", "D"):
            f = getattr(law, attr, None)
            if isinstance(f, fem.Function):
                fields[f"law.{attr}"] = f
    if scene.epm is not None:
        for name in ("cut", "pressurised", "weight", "normal", "gap"):
            fields[f"cut.{name}"] = getattr(scene.epm.cells, name)
    return fields


def _cell_arrays(scene) -> dict[str, np.ndarray]:
    """Numpy state per local cell (cell order): the damage law's failure mode."""
    modes = [h.mode for h in scene.hooks.hooks if isinstance(getattr(h, "mode", None), np.ndarray)]
    return {"law.mode": modes[0]} if modes else {}


def _dg0_view(f: fem.Function) -> tuple[np.ndarray, np.ndarray]:
    """(values as (dofs, block size), dof of every local cell)."""
    dofs, bs = compat.cell_dofs(f.function_space)
    return f.x.array.reshape(-1, bs), dofs[:, 0]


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


def _gather_sorted(comm: MPI.Comm, keys: np.ndarray, arrays: dict[str, np.ndarray]) -> dict | None:
    """Rows of every rank on rank 0, sorted by key (keys unique across ranks)."""
    parts = comm.gather((keys, arrays), root=0)
    if comm.rank != 0:
        return None
    all_keys = np.concatenate([k for k, _ in parts])
    order = np.argsort(all_keys, kind="stable")
    out = {name: np.concatenate([a[name] for _, a in parts])[order] for name in arrays}
    return out | {"keys": all_keys[order]}


def save(scene, directory: str | os.PathLike, state: dict) -> Path:
    """Write the scene's state and the JSON-able `state` (must hold "step") to `directory` (collective).
    Returns the path of state.json."""
    comm = scene.domain.comm
    directory = Path(directory)
    domain, u = scene.domain, scene.u
    n_owned = compat.owned_cells(domain)
    cells = compat.original_cell_index(domain)[:n_owned]
    arrays = {}
    n_dofs = u.function_space.dofmap.index_map.size_local
    values = u.x.array.reshape(-1, u.function_space.dofmap.index_map_bs)[:n_dofs]
    arrays["node.u"] = _gather(comm, compat.dof_input_node_index(u.function_space)[:n_dofs], values)
    for name, f in _cell_fields(scene).items():
        values, dofs = _dg0_view(f)
        arrays[f"cell.{name}"] = _gather(comm, cells, values[dofs[:n_owned]])
    for name, a in _cell_arrays(scene).items():
        arrays[f"cell.{name}"] = _gather(comm, cells, a[:n_owned])
    if scene.epm is not None:
        part = scene.epm.cells.partition
        owned = {name: getattr(part, name) for name in PARTITION_FIELDS}
        owned["vertices"] = compat.cell_input_vertices(domain)[part.cells]
        gathered = _gather_sorted(comm, compat.original_cell_index(domain)[part.cells], owned)
        if gathered is not None:
            arrays |= {f"part.{name}": a for name, a in gathered.items()}
    path = directory / STATE
    if comm.rank == 0:
        directory.mkdir(parents=True, exist_ok=True)
        npz = f"state-{int(state['step']):06d}.npz"
        tmp = directory / (npz + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, directory / npz)
        meta = {"format": FORMAT, "arrays": npz, "ranks": comm.size,
                "solver_force_scale": float(scene.solver.force_scale)}
        if scene.volume_control is not None:
            meta |= scene.volume_control.state()
        write_json_atomic(path, meta | state)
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


def load(scene, directory: str | os.PathLike) -> dict:
    """Restore the scene's state from `directory` (collective; any number of ranks). Returns the JSON
    state (step, fraction, ... as saved); the load is set to its fraction."""
    directory = Path(directory)
    state = read_state(directory)
    domain, u = scene.domain, scene.u
    with np.load(directory / state["arrays"]) as data:
        saved = {name: data[name] for name in data.files}
    nodes = compat.dof_input_node_index(u.function_space)
    u.x.array.reshape(-1, u.function_space.dofmap.index_map_bs)[:] = saved["node.u"][nodes]
    u.x.scatter_forward()
    cells = compat.original_cell_index(domain)
    for name, f in _cell_fields(scene).items():
        values, dofs = _dg0_view(f)
        values[dofs] = saved[f"cell.{name}"][cells]
        f.x.scatter_forward()
    for name, a in _cell_arrays(scene).items():
        a[:] = saved[f"cell.{name}"][cells]
    if scene.epm is not None:
        scene.epm.cells.partition = _owned_partition(domain, saved)
    for hooks in scene.hooks.hooks:
        if hasattr(hooks, "update_integrity"):
            hooks.update_integrity()
    scene.solver.set_force_scale(float(state["solver_force_scale"]))
    scene.set_load(float(state["fraction"]))
    if scene.volume_control is not None:
        scene.volume_control.restore_state(state)
    return state


def _owned_partition(domain, saved: dict) -> Partition:
    """The saved cut cells this rank owns, with local cell indices and side_b in local vertex order."""
    n_owned = compat.owned_cells(domain)
    original = compat.original_cell_index(domain)[:n_owned]
    order = np.argsort(original)
    keys = saved["part.keys"]
    pos = np.searchsorted(original[order], keys).clip(max=max(n_owned - 1, 0))
    mine = (original[order][pos] == keys) if n_owned else np.zeros(len(keys), dtype=bool)
    local = order[pos[mine]].astype(np.int64)
    arrays = {name: saved[f"part.{name}"][mine] for name in PARTITION_FIELDS}
    # side_b per vertex: match the saved vertices' input nodes to this rank's local vertex order
    same = compat.cell_input_vertices(domain)[local][:, :, None] == saved["part.vertices"][mine][:, None, :]
    arrays["side_b"] = np.take_along_axis(arrays["side_b"], same.argmax(axis=2), axis=1)
    return merge(Partition.empty(), Partition(cells=local, **arrays))
