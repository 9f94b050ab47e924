"""Results people and ParaView can read: VTX time series, history.csv, summary.json, PNG figures.

Every writer flushes after each step and summary.json is replaced atomically (write, then rename), so
a killed run leaves readable outputs up to its last step. Rank 0 writes the CSV/JSON/PNG files; the
VTX writers are collective.
"""

from __future__ import annotations

import csv
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from rockfrac_fx import compat


def write_json_atomic(path: Path, data: dict) -> None:
    """Write JSON to `path` via a temporary file and a rename (never a half-written file)."""
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=1, default=json_default)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


class RunOutput:
    """The output directory of one run: fields per step, the history table, the summary."""

    def __init__(self, out_dir: str | os.PathLike, comm: MPI.Comm, fields: list[fem.Function],
                 columns: list[str], resume_step: int | None = None):
        """resume_step: a restarted run. history.csv keeps its rows up to that step and is appended to;
        the field series go to new files <fields>_restartNNNN.bp (the earlier ones stay readable)."""
        self.dir = Path(out_dir)
        self.comm = comm
        self.rank0 = comm.rank == 0
        if self.rank0:
            self.dir.mkdir(parents=True, exist_ok=True)
        comm.barrier()
        self._writers = []
        for group in _group_by_space(fields):
            name = "_".join(f.name for f in group)
            if resume_step is not None:
                name += f"_restart{resume_step:04d}"
            self._writers.append(compat.vtx_writer(comm, str(self.dir / f"{name}.bp"), group))
        self.columns = columns
        self._csv = None
        if self.rank0:
            history = self.dir / "history.csv"
            resume = resume_step is not None and history.exists()
            if resume:
                _truncate_history(history, resume_step, columns)
            self._csv_file = open(history, "a" if resume else "w", newline="")
            self._csv = csv.DictWriter(self._csv_file, fieldnames=columns)
            if not resume:
                self._csv.writeheader()
            self._csv_file.flush()

    def write_fields(self, time: float) -> None:
        for writer in self._writers:
            writer.write(time)

    def write_row(self, row: dict) -> None:
        if self._csv is not None:
            self._csv.writerow({k: row.get(k, "") for k in self.columns})
            self._csv_file.flush()

    def write_summary(self, summary: dict) -> None:
        if self.rank0:
            write_json_atomic(self.dir / "summary.json", summary)

    def close(self) -> None:
        for writer in self._writers:
            writer.close()
        self._writers = []
        if self._csv is not None:
            self._csv_file.close()
            self._csv = None


def _truncate_history(path: Path, step: int, columns: list[str]) -> None:
    """Keep the complete rows up to `step` of a history.csv, under the header `columns` (atomically): a
    run resumed by a version that writes more columns leaves them empty in the earlier rows, and one
    that writes fewer drops them."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header = rows[0] if rows else []
    keep = []
    for row in rows[1:]:
        try:
            if len(row) == len(header) and int(float(row[0])) <= step:
                keep.append(dict(zip(header, row, strict=True)))
        except ValueError:
            pass
    tmp = path.with_suffix(".csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(keep)
    os.replace(tmp, path)


def _group_by_space(fields: list[fem.Function]) -> list[list[fem.Function]]:
    """VTX needs one element per file: group the fields by their function space's element."""
    groups: dict[str, list[fem.Function]] = {}
    for f in fields:
        groups.setdefault(repr(f.function_space.ufl_element()), []).append(f)
    return list(groups.values())


def plot_curve(path: Path, x: np.ndarray, y: np.ndarray, xlabel: str, ylabel: str, title: str,
               unstable: np.ndarray | None = None) -> None:
    """Load–displacement style PNG; unstable steps (snap-back jumps) are marked in red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.plot(x, y, "-o", ms=2.5, lw=1.2)
    if unstable is not None and unstable.any():
        ax.plot(x[unstable], y[unstable], "rx", ms=7, label="unstable (snap-back jump)")
        ax.legend()
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def gather_cells(domain, mask: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Vertex coordinates (k, 4, 3) and values (k,) of the owned cells in `mask`, gathered on rank 0."""
    n = compat.owned_cells(domain)
    coords = compat.cell_vertex_coordinates(domain)[:n][mask[:n]]
    vals = values[:n][mask[:n]]
    parts = domain.comm.gather((coords, vals), root=0)
    if domain.comm.rank != 0:
        return None
    return (np.concatenate([p[0] for p in parts]).reshape(-1, 4, 3), np.concatenate([p[1] for p in parts]))


def render_cells(path: Path, coords: np.ndarray, values: np.ndarray, bounds: np.ndarray, title: str,
                 scalar_name: str = "value") -> None:
    """Off-screen PNG of a set of tetrahedra (e.g. the damaged region) inside the domain's outline."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=(900, 700))
    box = pv.Box(bounds=(bounds[0, 0], bounds[1, 0], bounds[0, 1], bounds[1, 1], bounds[0, 2], bounds[1, 2]))
    plotter.add_mesh(box, style="wireframe", color="black")
    if len(values):
        k = len(values)
        cells = np.hstack([np.full((k, 1), 4), np.arange(4 * k).reshape(k, 4)]).ravel()
        grid = pv.UnstructuredGrid(cells, np.full(k, pv.CellType.TETRA), coords.reshape(-1, 3))
        grid.cell_data[scalar_name] = values
        plotter.add_mesh(grid, scalars=scalar_name, cmap="inferno_r", show_edges=False)
    plotter.add_text(title, font_size=10)
    plotter.view_isometric()
    plotter.screenshot(str(path))
    plotter.close()


@dataclass(frozen=True)
class Crack:
    """The crack on rank 0: one section polygon per owned cut cell (k, 4, 3; a NaN 4th row for a
    triangle) and the step that cut it (0: a flaw given before the first step)."""

    polygons: np.ndarray
    cut_step: np.ndarray

    def __len__(self) -> int:
        return len(self.polygons)

    def select(self, mask: np.ndarray) -> Crack:
        return Crack(self.polygons[mask], self.cut_step[mask])


def gather_crack(cells, comm: MPI.Comm) -> Crack | None:
    """The sections and cut steps of the owned cut cells of `cells` (an epm CutCells), on rank 0."""
    part = cells.partition
    parts = comm.gather((part.polygon, cells.cut_step[part.cells]), root=0)
    if comm.rank != 0:
        return None
    return Crack(np.concatenate([p[0] for p in parts]).reshape(-1, 4, 3),
                 np.concatenate([p[1] for p in parts]))


def crack_surface(crack: Crack):
    """A pyvista PolyData of the crack: one triangle or quadrilateral per cut cell, with its cut step as
    the cell data `cut_step` (what ParaView colours by)."""
    import pyvista as pv

    polygons = crack.polygons
    tri = np.isnan(polygons[:, 3, 0])
    faces, points, steps = [], [], []
    offset = 0
    for count, mask in ((3, tri), (4, ~tri)):
        group = polygons[mask, :count]
        k = len(group)
        if k == 0:
            continue
        points.append(group.reshape(-1, 3))
        ids = offset + np.arange(count * k).reshape(k, count)
        faces.append(np.hstack([np.full((k, 1), count), ids]).ravel())
        steps.append(crack.cut_step[mask])
        offset += count * k
    if not points:
        return pv.PolyData()
    surface = pv.PolyData(np.vstack(points), np.concatenate(faces))
    surface.cell_data["cut_step"] = np.concatenate(steps)
    return surface


class CrackWriter:
    """Crack surfaces per step: cracks/crack_NNNN.vtp, a cracks.pvd time series, and a PNG at the end."""

    def __init__(self, out_dir: Path, comm: MPI.Comm):
        self.dir = Path(out_dir) / "cracks"
        self.comm = comm
        self.entries: list[tuple[float, str]] = []
        if comm.rank == 0:
            self.dir.mkdir(parents=True, exist_ok=True)

    def write(self, cells, step: int) -> Crack | None:
        """Write the sections of `cells` (an epm CutCells) as the crack of `step` (collective)."""
        crack = gather_crack(cells, self.comm)
        name = f"crack_{step:04d}.vtp"
        self.entries.append((float(step), f"cracks/{name}"))   # on every rank: callers branch on it
        if self.comm.rank != 0:
            return None
        crack_surface(crack).save(str(self.dir / name))
        rows = "\n".join(f'    <DataSet timestep="{t:g}" file="{f}"/>' for t, f in self.entries)
        pvd = f'<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n  <Collection>\n{rows}\n'
        pvd += "  </Collection>\n</VTKFile>\n"
        tmp = self.dir.parent / "cracks.pvd.tmp"
        tmp.write_text(pvd)
        os.replace(tmp, self.dir.parent / "cracks.pvd")
        return crack


def render_cracks(path: Path, crack: Crack, bounds: np.ndarray, title: str) -> None:
    """Off-screen PNG of the crack surface inside the domain's outline: the given flaws (cut step 0) in
    grey, the grown sections coloured by the step that cut them."""
    import pyvista as pv

    pv.OFF_SCREEN = True
    plotter = pv.Plotter(off_screen=True, window_size=(900, 700))
    box = pv.Box(bounds=(bounds[0, 0], bounds[1, 0], bounds[0, 1], bounds[1, 1], bounds[0, 2], bounds[1, 2]))
    plotter.add_mesh(box, style="wireframe", color="black")
    flaws = crack.cut_step <= 0
    if flaws.any():
        plotter.add_mesh(crack_surface(crack.select(flaws)), color="lightgray", show_edges=True,
                         edge_color="gray")
    if (~flaws).any():
        plotter.add_mesh(crack_surface(crack.select(~flaws)), scalars="cut_step", cmap="viridis",
                         show_edges=True, edge_color="gray", scalar_bar_args={"title": "step cut"})
    plotter.add_text(title, font_size=10)
    plotter.view_isometric()
    plotter.screenshot(str(path))
    plotter.close()


def read_crack_polygons(path: str | os.PathLike) -> tuple[list[np.ndarray], np.ndarray | None]:
    """The section polygons of a crack_NNNN.vtp (each (3 or 4, 3)) and their `cut_step`, or None in a
    file written without it (post-processing)."""
    import pyvista as pv

    surface = pv.read(str(path))
    faces, polygons, i = surface.faces, [], 0
    while i < len(faces):
        polygons.append(surface.points[faces[i + 1: i + 1 + faces[i]]])
        i += faces[i] + 1
    steps = surface.cell_data["cut_step"] if "cut_step" in surface.cell_data else None
    return polygons, None if steps is None else np.asarray(steps)


def section_frames(polygons: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (k, 3) (the corners' mean) and unit normals (k, 3) (from the first three corners, in
    their order) of planar section polygons."""
    centroids, normals = [], []
    for corners in polygons:
        normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
        centroids.append(corners.mean(axis=0))
        normals.append(normal / np.linalg.norm(normal))
    return np.reshape(centroids, (-1, 3)), np.reshape(normals, (-1, 3))


def read_crack_sections(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Centroids (k, 3) and unit normals (k, 3) of the sections in a crack_NNNN.vtp (post-processing;
    `section_frames`)."""
    return section_frames(read_crack_polygons(path)[0])
