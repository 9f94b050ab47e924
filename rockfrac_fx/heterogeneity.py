"""Weibull-distributed material fields (paper eq. 12), identical for any number of MPI ranks.

    f(m) = (a/m0) (m/m0)^(a−1) exp[−(m/m0)^a],   mean m0 Γ(1 + 1/a),   variance m0² [Γ(1+2/a) − Γ(1+1/a)²]

A field is given by its mean (m0 = mean/Γ(1+1/a), docs/design.md §5), shape a and seed. The whole global
array of samples is drawn from numpy's Generator(PCG64(seed)) on every rank and each cell takes the
sample of its ORIGINAL (input) cell index, so the field does not depend on the partition. Fields drawn
with the same seed are perfectly rank-correlated (the same uniform stream): give stiffness and strength
different seeds. Heterogeneity is opt-in: laws take plain numbers unless a field is passed.
"""

from __future__ import annotations

import math

import numpy as np
from dolfinx import fem, mesh

from rockfrac_fx import compat
from rockfrac_fx.validate import check_finite_range, check_int_range


def weibull_scale(mean: float, shape: float) -> float:
    """Scale m0 of the Weibull distribution of shape `shape` whose mean is `mean`: mean / Γ(1 + 1/a)."""
    check_finite_range("mean", mean, low=0.0, low_open=True)
    check_finite_range("shape", shape, low=0.0, low_open=True, hint=" (Weibull shape a)")
    return mean / math.gamma(1.0 + 1.0 / shape)


def weibull_samples(count: int, mean: float, shape: float, seed: int) -> np.ndarray:
    """`count` Weibull samples of the given mean and shape, sample i the same for any count > i."""
    scale = weibull_scale(mean, shape)
    check_int_range("seed", seed, low=0)
    check_int_range("count", count, low=0)
    rng = np.random.Generator(np.random.PCG64(seed))
    return scale * rng.weibull(shape, count)


def weibull_field(domain: mesh.Mesh, mean: float, shape: float, seed: int,
                  name: str = "weibull") -> fem.Function:
    """DG0 field whose value in each cell is sample `original_cell_index` of weibull_samples (collective:
    the global cell count comes from the index map); owned and ghost cells are filled alike."""
    count = domain.topology.index_map(domain.topology.dim).size_global
    samples = weibull_samples(count, mean, shape, seed)
    original = compat.original_cell_index(domain)
    if original.size and (original.min() < 0 or original.max() >= count):
        raise RuntimeError(f"original cell indices outside [0, {count}): cannot key samples by them")
    field = fem.Function(compat.dg0_space(domain), name=name)
    dofs = compat.cell_dofs(field.function_space)[0][:, 0]
    field.x.array[dofs] = samples[original]
    return field
