"""What the two VMIB compression cubes (cases/two_inclined_cracks.py, cases/elliptical_crack.py) share:
a 1 m cube, supports invariant under the half-turn about the y axis, flaws placed clear of the grid's
nodes and section centroids, the scene of the options, and the compression curve.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

import numpy as np
from mpi4py import MPI

from meshes.box import box_mesh, box_points_cells
from rockfrac_fx.case import Curve, contact, vmib_law
from rockfrac_fx.cli import solver_options
from rockfrac_fx.epm.flaws import Flaw
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.epm.partition import cut_tetrahedra
from rockfrac_fx.loading import Displacement, Face, Fixed, Point
from rockfrac_fx.materials.vmib import VMIBParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.validate import ParameterError

L = 1.0
COMPRESSION = Curve(xlabel="shortening [mm]", ylabel="compressive force [kN]", x_scale=-1e3, y_scale=-1e-3)


def off_node_shift(center: np.ndarray, normal: np.ndarray, nodes, h: float) -> float:
    """Shift s along the normal (|s| ≤ h/2) that moves the plane through `center` away from the grid
    nodes: the smallest |s| whose closest node is at least 90 % of the best clearance reachable (a plane
    through mesh nodes is legal, but cuts slivers; the demo offsets its notch by half a cell likewise)."""
    axes = [np.arange(n) * L / (n - 1) for n in nodes]
    x = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    d = (x - center) @ normal
    shifts = np.array(sorted(np.linspace(-0.5, 0.5, 33) * h, key=lambda s: (abs(s), s)))
    clearance = np.array([np.abs(d - s).min() for s in shifts])
    return float(shifts[np.argmax(clearance >= 0.9 * clearance.max())])


def check_resolves(nodes, across: float, option: str) -> float:
    """The cell size h = L/(min(nodes) − 1), after checking that the mesh resolves a flaw `across` m
    across (its smallest extent): a flaw under one cell cuts a cell or none, and no face clearance in
    cells means anything. The nodes are named first: with the flaw in its range they are the culprit."""
    h = L / (min(nodes) - 1)
    if across < h:
        fewest = math.ceil(1 + L / across)
        raise ParameterError(f"nodes = {' '.join(map(str, nodes))}: cells of {h:.4g} m are larger than the "
                             f"flaw ({option}: {across:.4g} m across); use at least {fewest} nodes per axis "
                             "or a larger flaw")
    return h


def built_half_lengths(flaws: list[Flaw]) -> dict[str, list[float]]:
    """The half lengths each flaw was built with (adjusted off the section centroids: see
    clear_of_sections), for summary.json's parameters."""
    return {f.name: [float(x) for x in f.half_lengths] for f in flaws}


def clear_of_sections(make: Callable[[float], Flaw], nodes, h: float) -> Flaw:
    """make(scale) with the scale of its half lengths in 1 ± h/(4a) that keeps the flaw's edge clearest
    of the section centroids of the cells its plane cuts: a cell is cut by a flaw when that centroid
    lies inside, and a centroid right on the edge would be decided by round-off (breaking the scene's
    symmetry). Numpy on the global grid: the same on every rank. The flaw must span a cell
    (`check_resolves`), so the scales stay in [0.5, 1.5]."""
    flaw = make(1.0)
    points, cells = box_points_cells((L, L, L), nodes)
    part = cut_tetrahedra(points[cells], flaw.center, flaw.normal)
    uv = flaw.in_plane_coords(part.centroid)

    def clearance(f: Flaw) -> float:
        a, b = f.half_lengths
        x, y = np.abs(uv[:, 0]) / a, np.abs(uv[:, 1]) / b
        edge = np.maximum(x, y) if f.shape == "rectangle" else np.hypot(x, y)
        return float(np.abs(edge - 1.0).min()) * a if len(uv) else 1.0

    span = h / (4 * flaw.half_lengths[0])
    scales = sorted(1.0 + np.linspace(-span, span, 17), key=lambda s: (abs(s - 1.0), s))
    flaws = [make(s) for s in scales]
    values = np.array([clearance(f) for f in flaws])
    return flaws[int(np.argmax(values >= 0.9 * values.max()))]


def centred_supports() -> list[Fixed]:
    """Bottom on rollers; lateral pins invariant under the 180° rotation about the y axis.
    A pin holds every node tied for nearest (a 2 × 2 patch at a face centre for even node counts)."""
    return [Fixed(Face("zmin"), (2,)),
            Fixed(Point((L / 2, L / 2, 0.0)), (0, 1)), Fixed(Point((L / 2, L / 2, L)), (0, 1)),
            Fixed(Point((L, L / 2, 0.0)), (1,)), Fixed(Point((0.0, L / 2, L)), (1,))]


def compression_scene(args: argparse.Namespace, flaws: list[Flaw], name: str,
                      comm: MPI.Comm = MPI.COMM_WORLD) -> Scene:
    """The VMIB cube with `flaws` (EPM, growing), on the centred supports, its top pushed down by
    steps × increment ε_t·L."""
    params = VMIBParameters()
    domain = box_mesh(comm, (L, L, L), tuple(args.nodes))
    epm = ElementPartition(domain, contact(args), flaws=flaws, grow=True)
    total = args.steps * args.increment * params.eps_t * L
    return Scene(domain, vmib_law(args, params), fixed=centred_supports(),
                 driven=[Displacement(Face("zmax"), 2, -total)], solver_options=solver_options(args), epm=epm,
                 name=name)
