"""cases/hydraulic_fractures.py (paper case 4) on a small mesh, up to the pressure of the first growth."""

import json
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from cases.hydraulic_fractures import main
from rockfrac_fx.validate import ParameterError

# nx + ny even: the mesh is invariant under the half-turn about the vertical axis that swaps the outer
# fractures. lebedev-14 integrates the VMIB elastic tensor exactly (degree 5 ≥ 4). Seven steps of 1 MPa
# stay below the pressure at which the first cell is cut (8 MPa on this mesh) but damage the rock.
NODES = ("8", "12", "8")
ARGS = ["--nodes", *NODES, "--radius", "0.3", "--spacing", "0.3", "--rule", "lebedev-14",
        "--steps", "7", "--pressure-step", "1e6"]


@pytest.fixture(scope="module")
def history(module_tmp):
    out = Path(module_tmp) / "hydraulic_fractures"
    assert main([*ARGS, "--out", str(out)]) == 0
    MPI.COMM_WORLD.barrier()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"]
    return np.genfromtxt(out / "history.csv", delimiter=",", names=True, dtype=None, encoding=None)


def test_outer_fractures_are_mirror_images(history):
    """The half-turn maps the lower fracture onto the upper one: equal opening volumes (1e-9 relative:
    the solves' round-off, amplified a little by the bond softening) and equal damaged-cell counts."""
    np.testing.assert_allclose(history["volume_lower"], history["volume_upper"], rtol=1e-9)
    np.testing.assert_array_equal(history["damaged_lower"], history["damaged_upper"])


def test_middle_fracture_is_shadowed_by_its_neighbours(history):
    """Stress shadow: the pressure in the outer fractures compresses the middle one from both sides, so at
    every pressure it opens less, and the rock at its front starts to soften later (bond integrity < 0.9,
    uncut cells), than the outer ones (the paper: "the exterior fractures propagate faster"). Softening
    must appear by the last step."""
    assert np.all(history["volume_middle"] > 0)
    assert np.all(history["volume_middle"] < history["volume_lower"])
    assert np.all(history["damaged_middle"] <= history["damaged_lower"])
    assert history["damaged_lower"][-1] > history["damaged_middle"][-1]


def test_slabs_partition_the_crack(history):
    """The slabs partition the block, so the per-fracture opening volumes (opening_volume restricted to a
    region) add up to the whole crack's, and the areas to the crack area (1e-12: summation order)."""
    volumes = history["volume_lower"] + history["volume_middle"] + history["volume_upper"]
    np.testing.assert_allclose(volumes, history["volume_total"], rtol=1e-12)
    areas = history["area_lower"] + history["area_middle"] + history["area_upper"]
    np.testing.assert_allclose(areas, history["crack_area"], rtol=1e-12)


@pytest.mark.parametrize("option, value, named", [("--spacing", "0.1", "spacing"),
                                                   ("--radius", "0.1", "radius"),
                                                   ("--pressure-step", "-1", "pressure-step")])
def test_bad_input_is_refused_with_the_parameter_named(option, value, named, shared_tmp):
    """A fracture closer than two cell layers to its neighbour, under two cells across, or a negative
    pressure step: refused before any mesh is built, naming the parameter."""
    with pytest.raises(ParameterError, match=named):
        main([*ARGS, option, value, "--out", str(Path(shared_tmp) / "bad")])
