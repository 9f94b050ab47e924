"""On-disk cache of generated gmsh meshes, keyed by a hash of their parameters.

Generated meshes are never committed: they live in `$ROCKFRAC_MESH_CACHE` (set by `bin/fx`), falling
back to `~/.cache/rockfrac_fx/meshes`. A file is named `<kind>-<hash>.msh`, the hash covering the
generator kind, its parameters, the gmsh version and `GENERATOR_VERSION` (bump it whenever a generator
changes the mesh it makes for the same parameters, so stale files are never reused). A `<kind>-<hash>.json`
beside each file records the parameters for humans. Writes are atomic (temporary file, then rename),
so concurrent runs and interrupted runs never leave a half-written mesh under the final name.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable
from pathlib import Path

__all__ = ["GENERATOR_VERSION", "atomic_write", "cache_key", "mesh_cache_dir", "msh_path"]

GENERATOR_VERSION = 1


def mesh_cache_dir(cache_dir: str | os.PathLike | None = None) -> Path:
    """Cache directory (created if missing): `cache_dir`, else $ROCKFRAC_MESH_CACHE, else ~/.cache/..."""
    if cache_dir is None:
        env = os.environ.get("ROCKFRAC_MESH_CACHE")
        cache_dir = env if env else Path.home() / ".cache" / "rockfrac_fx" / "meshes"
    path = Path(cache_dir)
    path.mkdir(parents=True, exist_ok=True)
    return path


def _canonical(params: dict) -> str:
    """Order-independent JSON of the parameters; floats via repr so 0.1 and 0.1000001 differ."""
    return json.dumps(params, sort_keys=True, separators=(",", ":"), default=float)


def cache_key(kind: str, params: dict, tool_version: str = "") -> str:
    """12-hex-digit hash of (kind, params, tool version, GENERATOR_VERSION)."""
    blob = _canonical({"kind": kind, "params": params, "tool": tool_version, "gen": GENERATOR_VERSION})
    return hashlib.sha256(blob.encode()).hexdigest()[:12]


def msh_path(
    kind: str, params: dict, tool_version: str = "", cache_dir: str | os.PathLike | None = None
) -> Path:
    """Path of the cached .msh file for these parameters (it may not exist yet)."""
    return mesh_cache_dir(cache_dir) / f"{kind}-{cache_key(kind, params, tool_version)}.msh"


def atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    """Call `write(tmp)` on a temporary sibling of `path` (same suffix, so tools that pick the format
    from the extension still work), then rename it onto `path`; the temporary is removed on failure."""
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_params(path: Path, kind: str, params: dict, tool_version: str) -> None:
    """Write the human-readable parameter record `<stem>.json` next to a cached mesh (atomic)."""
    record = {"kind": kind, "params": params, "tool": tool_version, "generator_version": GENERATOR_VERSION}
    atomic_write(
        path.with_suffix(".json"),
        lambda tmp: tmp.write_text(json.dumps(record, indent=2, sort_keys=True, default=float) + "\n"),
    )
