"""Weibull heterogeneity (paper eq. 12): sampler moments, rank-independent fields, a heterogeneous
damage cylinder that is the same serially and on 2 ranks and weakens as the Weibull shape falls."""

import math

import numpy as np
import pytest
from mpi4py import MPI

from meshes.box import box_mesh
from meshes.gmsh_shapes import cylinder_mesh
from rockfrac_fx import compat
from rockfrac_fx.heterogeneity import weibull_field, weibull_samples, weibull_scale
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials.damage import Damage, DamageParameters
from rockfrac_fx.scene import Scene
from rockfrac_fx.solver import SolverOptions
from rockfrac_fx.stepping import LoadStepper, StepperOptions
from rockfrac_fx.validate import ParameterError

# Paper Table 2 and §6: E = 73.5 GPa (Weibull a = 5), σ_c = 50 MPa, ν = 0.25, cylinder H = 2 m, r = 0.5 m.
E, SIGMA_C, H, R = 73.5e9, 50e6, 2.0, 0.5


def raw_moment(mean: float, shape: float, k: int) -> float:
    """E[X^k] = m0^k Γ(1 + k/a)."""
    return weibull_scale(mean, shape) ** k * math.gamma(1 + k / shape)


@pytest.mark.serial
@pytest.mark.parametrize("shape", [1.0, 3.0, 5.0, 50.0])
def test_sampler_mean_and_variance(shape):
    """200,000 samples of mean 73.5e9: sample mean vs m0 Γ(1+1/a) and variance vs
    m0² [Γ(1+2/a) − Γ(1+1/a)²] within 4 standard errors (SE of the mean √(var/N); of the variance
    √((μ4 − var²)/N) with the exact fourth central moment). The seed is fixed, so the test is
    deterministic; a correct sampler exceeds 4 SE with probability 6e-5 for a random seed."""
    n, mean = 200_000, 73.5e9
    x = weibull_samples(n, mean, shape, seed=20240)
    m1, m2, m3, m4 = (raw_moment(mean, shape, k) for k in (1, 2, 3, 4))
    assert m1 == pytest.approx(mean, rel=1e-14)
    var = m2 - m1**2
    g1, g2 = math.gamma(1 + 1 / shape), math.gamma(1 + 2 / shape)
    assert var == pytest.approx(weibull_scale(mean, shape) ** 2 * (g2 - g1**2), rel=1e-12)
    mu4 = m4 - 4 * m1 * m3 + 6 * m1**2 * m2 - 3 * m1**4
    assert abs(x.mean() - m1) <= 4 * math.sqrt(var / n)
    assert abs(x.var(ddof=1) - var) <= 4 * math.sqrt((mu4 - var**2) / n)


@pytest.mark.serial
def test_samples_are_a_prefix_stream_and_seeds_differ():
    """Sample i does not depend on how many are drawn (exact), and another seed gives another field."""
    a, b = weibull_samples(1000, 1.0, 4.0, seed=5), weibull_samples(10, 1.0, 4.0, seed=5)
    np.testing.assert_array_equal(a[:10], b)
    assert not np.array_equal(a, weibull_samples(1000, 1.0, 4.0, seed=6))


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"mean": 0.0}, "mean"), ({"shape": 0.0}, "shape"), ({"shape": math.inf}, "shape"),
    ({"seed": -1}, "seed"), ({"seed": 1.5}, "seed"),
])
def test_parameters_are_checked(kwargs, name):
    with pytest.raises(ParameterError, match=name):
        weibull_samples(10, **({"mean": 1.0, "shape": 3.0, "seed": 0} | kwargs))


def global_by_original(domain, values: np.ndarray) -> np.ndarray:
    """Owned cell values gathered on every rank into one array indexed by original cell index."""
    n = compat.owned_cells(domain)
    keys = domain.comm.allgather(compat.original_cell_index(domain)[:n])
    vals = domain.comm.allgather(values[:n])
    out = np.full(domain.topology.index_map(3).size_global, np.nan)
    for k, v in zip(keys, vals, strict=True):
        out[k] = v
    return out


def cell_values(field) -> np.ndarray:
    return field.x.array[compat.cell_dofs(field.function_space)[0][:, 0]]


@pytest.mark.parallel
def test_field_is_rank_independent(comm):
    """The field on COMM_WORLD, gathered by original cell index, equals the COMM_SELF build and sample
    `original index` of the global stream, exactly (the same numbers, only placed)."""
    lengths, nodes = (1.0, 1.0, 2.0), (4, 4, 6)
    fields = [weibull_field(box_mesh(c, lengths, nodes), 50e6, 4.0, seed=7) for c in (comm, MPI.COMM_SELF)]
    world, serial = (global_by_original(f.function_space.mesh, cell_values(f)) for f in fields)
    np.testing.assert_array_equal(world, serial)
    np.testing.assert_array_equal(world, weibull_samples(len(world), 50e6, 4.0, seed=7))


def cylinder_compression(comm, shape: float, steps: int = 16):
    """Uniaxial compression of a coarse cylinder (626 tets), base clamped, top driven to ε = 0.8 σ_c/E:
    E Weibull a = 5 (seed 1), σ_c Weibull `shape` (seed 2), Mohr–Coulomb with the stress tension
    cut-off. Returns (law, mesh, mean axial stress per step)."""
    domain = cylinder_mesh(comm, height=H, radius=R, size=0.25)
    params = DamageParameters(E=weibull_field(domain, E, 5.0, seed=1),
                              sigma_c=weibull_field(domain, SIGMA_C, shape, seed=2), tension_onset="stress")
    law = Damage(params)
    area = math.pi * R**2
    scene = Scene(domain, law, [Fixed(Face("zmin"), (0, 1, 2))],
                  [Displacement(Face("zmax"), 2, -0.8 * SIGMA_C / E * H)],
                  solver_options=SolverOptions(atol=1e-12 * SIGMA_C * area))   # newtons: ~4e7 N peak
    stress = []
    LoadStepper(scene,
                StepperOptions(initial_step=1 / steps, max_step=1 / steps, growth=1.0),
                on_step=lambda r: stress.append(-scene.reactions()[0] / area)).run()
    return law, domain, np.array(stress)


@pytest.mark.parallel
def test_heterogeneous_cylinder_parallel_equals_serial(comm):
    """The damage field keyed by original cell index and the stress history on COMM_WORLD equal a COMM_SELF
    run: D to 1e-8 absolute, stresses to 1e-7 relative (LU, identical steps; two solves stopped at
    Newton's rtol 1e-9 differ by that times the conditioning, which the post-peak cascades raise; a cell
    damaged on one side only would differ by ≥ 0.5). The run must damage cells and pass its peak."""
    runs = [cylinder_compression(c, 3.0) for c in (comm, MPI.COMM_SELF)]
    (law_w, mesh_w, stress_w), (law_s, mesh_s, stress_s) = runs
    D_world = global_by_original(mesh_w, cell_values(law_w.D))
    D_serial = global_by_original(mesh_s, cell_values(law_s.D))
    assert np.count_nonzero(D_serial) > 0.1 * len(D_serial)
    np.testing.assert_allclose(D_world, D_serial, rtol=0, atol=1e-8)
    np.testing.assert_allclose(stress_w, stress_s, rtol=1e-7)
    assert stress_s[-1] < 0.5 * stress_s.max()


@pytest.mark.serial
def test_peak_stress_falls_with_weibull_shape(comm):
    """Same seeds, strength shape a = 50 (nearly uniform) vs a = 3 (scattered): the weak tail of a = 3
    starts damage early and the peak falls. Measured on this mesh: 0.59 σ_c vs 0.44 σ_c (the clamped
    base concentrates stress); asserted with a margin: peak(3) < 0.85 peak(50). Serial only: the
    parallel path is the test above."""
    peaks = {a: cylinder_compression(comm, a)[2].max() for a in (50.0, 3.0)}
    assert peaks[3.0] < 0.85 * peaks[50.0]
