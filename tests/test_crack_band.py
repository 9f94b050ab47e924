"""The crack band's geometry (rockfrac_fx/materials/crack_band.py, pure numpy) and its refusal of a mesh
too coarse for the fracture energy."""

import math

import numpy as np
import pytest
from mpi4py import MPI
from scipy.optimize import minimize

from meshes.box import box_mesh
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials import vmib
from rockfrac_fx.materials.crack_band import extent, opening_directions, tetra_width
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.validate import ParameterError

CORNER = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]])


def fibonacci_sphere(count: int) -> np.ndarray:
    """`count` nearly uniform unit vectors."""
    i = np.arange(count) + 0.5
    z = 1 - 2 * i / count
    phi = math.pi * (1 + 5**0.5) * i
    r = np.sqrt(1 - z**2)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def test_width_of_the_corner_tetrahedron_is_its_height_over_the_slanted_face():
    """The corner tetrahedron of the unit cube: heights 1, 1, 1 and 1/√3 (over the face x + y + z = 1),
    opposite-edge distances 1/√2: its width is 1/√3."""
    assert tetra_width(CORNER)[0] == pytest.approx(1 / math.sqrt(3), rel=1e-14)


def test_width_is_the_smallest_extent_over_all_directions():
    """For random tetrahedra the extent along every one of 20,000 directions is at least the width
    (1e-12: round-off), and minimising the extent over the sphere from the best of them (Nelder–Mead in
    two angles, an independent search) finds the width to 1e-6 (the simplex's tolerance; the minimum
    is a kink, where vertex–face or edge–edge contact changes)."""
    rng = np.random.default_rng(7)
    tets = rng.normal(size=(10, 4, 3))
    directions = fibonacci_sphere(20_000)
    width = tetra_width(tets)

    def extent_at(angles, tet):
        theta, phi = angles
        along = tet @ np.array([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)])
        return along.max() - along.min()

    for tet, w in zip(tets, width, strict=True):
        along = tet @ directions.T
        extents = along.max(axis=0) - along.min(axis=0)
        assert extents.min() >= w * (1 - 1e-12)
        best = directions[np.argmin(extents)]
        start = [math.acos(np.clip(best[2], -1, 1)), math.atan2(best[1], best[0])]
        found = minimize(extent_at, start, args=(tet,), method="Nelder-Mead",
                         options={"xatol": 1e-10, "fatol": 1e-12, "maxiter": 4000})
        assert found.fun == pytest.approx(w, rel=1e-6)


def test_extent_along_an_axis_is_the_side_of_the_box_the_tetrahedron_spans():
    box = CORNER * np.array([0.3, 0.2, 0.1])
    for axis, side in enumerate((0.3, 0.2, 0.1)):
        assert extent(box, np.eye(3)[axis][None])[0] == pytest.approx(side, rel=1e-14)


def test_opening_is_the_most_tensile_principal_direction():
    """A strain with principal values 1, 3, 2 along rotated axes opens along the axis of the 3."""
    rotation = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    strain = rotation @ np.diag([1.0, 3.0, 2.0]) @ rotation.T
    n = opening_directions(strain[None])[0]
    assert abs(n @ rotation[:, 1]) == pytest.approx(1.0, rel=1e-12)


def test_a_mesh_too_thick_for_the_fracture_energy_is_refused_naming_the_option():
    """One 1 m cube split in five tetrahedra: four corner ones 1/√3 m thick and the central regular one
    (edge √2 m), whose opposite edges are 1 m apart. G_f = 10 J/m² over either is below the 1621 J/m³
    the paper's bonds dissipate before the band's default onset: refused when the law is built, naming
    fracture-energy, the thickest cell allowed (G_f over that density) and the mesh's thickest, 1 m."""
    pre = vmib.separation_energy(30.5e9, 0.2, 0.105e-3, 0.15, 4.0, part="pre")
    domain = box_mesh(MPI.COMM_WORLD, (1.0, 1.0, 1.0), (2, 2, 2))
    law = vmib.VMIB(vmib.VMIBParameters(), get_rule("lebedev-14"), fracture_energy=10.0)
    fixed, driven = [Fixed(Face("zmin"), (2,))], [Displacement(Face("zmax"), 2, 1e-4)]
    with pytest.raises(ParameterError, match=rf"fracture-energy = 10 J/m²: only cells under {10 / pre:.4g} m "
                                             r"thick .* the thickest cell is 1 m thick"):
        Scene(domain, law, fixed, driven, name="refused")
