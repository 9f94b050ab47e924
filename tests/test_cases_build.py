"""Every case script has the same shape — parser(), build(args, comm) -> Scene, main(argv) — and every
scene builds on a tiny mesh without running: its material, boundary conditions, stateful parts and
(for displacement-driven scenes) dissipation control are in place, and the load fraction starts at 0."""

import pytest

from cases import (
    demo_notched_tension,
    elliptical_crack,
    heterogeneous_cylinder,
    hydraulic_fractures,
    prism_circular_crack,
    sneddon_penny,
    two_horizontal_cracks,
    two_inclined_cracks,
    weak_layer_bar,
)
from rockfrac_fx.scene import Scene

RULE = ["--rule", "lebedev-14"]
TINY = {
    "demo": (demo_notched_tension, [*RULE, "--nodes", "5", "5", "7"], True),
    "two horizontal cracks": (two_horizontal_cracks, [*RULE, "--nodes", "6", "8", "12"], True),
    "two inclined cracks": (two_inclined_cracks, [*RULE, "--nodes", "9", "9", "9"], True),
    "elliptical crack": (elliptical_crack, [*RULE, "--nodes", "9", "9", "9"], True),
    "hydraulic, pressure": (hydraulic_fractures, [*RULE, "--nodes", "8", "12", "8", "--radius", "0.3",
                                                  "--spacing", "0.3"], False),
    "hydraulic, volume": (hydraulic_fractures, [*RULE, "--nodes", "8", "12", "8", "--radius", "0.3",
                                                "--spacing", "0.3", "--control", "volume"], False),
    "cylinder": (heterogeneous_cylinder, ["--mesh-size", "0.3"], True),
    "prism": (prism_circular_crack, ["--mesh-size", "0.03", "--refine-size", "0.01"], True),
    "sneddon": (sneddon_penny, ["--cells", "3"], False),
    "weak-layer bar": (weak_layer_bar, [*RULE, "--layers", "4"], True),
}


@pytest.mark.parametrize("name", list(TINY))
def test_every_scene_builds(comm, name):
    module, argv, driven = TINY[name]
    assert callable(module.main)
    args = module.parser().parse_args(argv)
    scene = module.build(args, comm)
    assert isinstance(scene, Scene)
    assert scene.load_fraction() == 0.0 and scene.total_load != 0.0
    assert (scene.path is not None) == driven
    keys = [part.key for part in scene.stateful]
    assert len(keys) == len(set(keys)) and keys[:2] == ["scene", "solver"]
    assert scene.domain.topology.index_map(3).size_global > 0
