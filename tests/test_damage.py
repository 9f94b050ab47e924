"""Damage law: closed forms of the pure functions, uniaxial box scenes, the point driver, irreversibility.

Sign convention (rockfrac_fx.materials.damage): strains and stresses are tension-positive; for
Mohr–Coulomb p1 = major compressive, p3 = minor compressive principal effective stress
(compression positive), F = p1 − p3 (1+sinφ)/(1−sinφ) ≥ σ_c. In uniaxial stress (|axial strain| = ε)
the law has the closed form, for an onset stress S (σ_t in tension, σ_c in compression by
Mohr–Coulomb, σ_t/ν in compression with the strain tension onset, where the lateral Poisson strain
fails first):

    σ = E ε                 for E ε < S
    σ = λ S                 for S ≤ E ε ≤ λ S/(1 − D_max)          (D = 1 − λ S/(E ε))
    σ = (1 − D_max) E ε     beyond                                    (D = D_max)
"""

import math
from dataclasses import replace

import numpy as np
import pytest
from dolfinx import fem
from mpi4py import MPI

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.heterogeneity import weibull_field
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials import damage
from rockfrac_fx.materials.damage import SHEAR, TENSION, Damage, DamageParameters
from rockfrac_fx.point import MODELS, damage_point, drive, parser
from rockfrac_fx.scene import Scene
from rockfrac_fx.solver import SolverOptions
from rockfrac_fx.stepping import LoadStepper, StepperOptions
from rockfrac_fx.validate import ParameterError

E, NU, SIGMA_T, SIGMA_C, PHI, LAM = 1.0e10, 0.25, 1.0e6, 1.0e7, 30.0, 0.1
LENGTHS = (1.0, 1.0, 2.0)        # cross-section 1 m², height 2 m
PLATEAU = LAM / (1 - 0.99)       # E ε / S where D reaches D_max (default D_max = 0.99): 10
# Homogeneous states are exact for P1 and LU: reactions to 1e-10 relative, D to 1e-12 absolute.
REL, D_TOL = 1e-10, 1e-12


def params(**kw) -> DamageParameters:
    return DamageParameters(**({"E": E, "nu": NU, "sigma_t": SIGMA_T, "sigma_c": SIGMA_C, "phi": PHI,
                                "lam": LAM} | kw))


def uniaxial_closed_form(strain: float, onset: float) -> tuple[float, float]:
    """(|σ|, D) of uniaxial stress at |axial strain| `strain` for onset stress `onset` (module docstring)."""
    x = E * strain / onset
    if x < 1:
        return E * strain, 0.0
    if x <= PLATEAU:
        return LAM * onset, 1 - LAM * onset / (E * strain)
    return (1 - 0.99) * E * strain, 0.99


def rollers():
    return [Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,)), Fixed(Face("zmin"), (2,))]


def box_scene(comm, law, total: float, nodes=(2, 2, 2)) -> Scene:
    domain = box_mesh(comm, LENGTHS, nodes)
    # atol in newtons, scaled to the forces here (~1e6 N): the default 1e-10 N is below round-off.
    options = SolverOptions(atol=1e-12 * SIGMA_C)
    return Scene(domain, law, rollers(), [Displacement(Face("zmax"), 2, total)], solver_options=options)


def fixed_steps(n: int) -> StepperOptions:
    return StepperOptions(initial_step=1 / n, max_step=1 / n, growth=1.0)


def owned_damage(law: Damage) -> np.ndarray:
    return law.D.x.array[: compat.owned_cells(law.D.function_space.mesh)]


# ---------------------------------------------------------------- pure functions


def principal_strains_of(stresses) -> np.ndarray:
    """(n, 3) ascending principal strains of principal effective stresses (isotropic compliance)."""
    s = np.asarray(stresses, dtype=float)
    eps = (s * (1 + NU) - NU * s.sum(axis=1, keepdims=True)) / E
    return np.sort(eps, axis=1)


def test_mohr_coulomb_onset_under_confinement():
    """Compression positive: with confinement p3 the shear onset is p1 = σ_c + p3 (1+sinφ)/(1−sinφ)
    (= σ_c + 3 p3 at φ = 30°). A relative margin of 1e-9 either side of the onset separates the
    states (round-off of the strain → stress round trip is ~1e-15)."""
    k = (1 + math.sin(math.radians(PHI))) / (1 - math.sin(math.radians(PHI)))
    assert k == pytest.approx(3.0, rel=1e-14)
    p3 = 2.0e6
    onset = SIGMA_C + k * p3
    states = [[-onset * f, -p3, -p3] for f in (1 - 1e-9, 1 + 1e-9)]
    eigs = principal_strains_of(states)
    p = {"E": E, "nu": NU, "sigma_t": 10 * SIGMA_C, "sigma_c": SIGMA_C, "phi": PHI}
    assert list(damage.failure_mode(eigs, **p, tension_onset="stress")) == [damage.NONE, SHEAR]
    D = damage.damage_update(eigs, np.zeros(2), **p, lam=LAM, D_max=0.99, tension_onset="stress")
    assert D[0] == 0.0
    # ε1 = major compressive principal strain magnitude: D = 1 − λ σ_c / (E ε1)
    assert D[1] == pytest.approx(1 - LAM * SIGMA_C / (E * -eigs[1, 0]), abs=D_TOL)


def test_tension_priority_and_no_shear_damage_without_compression():
    """Tension cut-off: a uniaxial compression of 2σ_c meets Mohr–Coulomb and (strain onset) the
    lateral tensile strain 2νσ_c/E ≥ σ_t/E; tension wins, D = 1 − λσ_t/(E ε_max). A tensile state that
    meets F ≥ σ_c has no compressive strain: no damage. Exact formulas: 1e-12."""
    p = {"E": E, "nu": NU, "sigma_t": SIGMA_T, "sigma_c": SIGMA_C, "phi": PHI}
    eigs = principal_strains_of([[-2 * SIGMA_C, 0.0, 0.0]])
    assert damage.failure_mode(eigs, **p)[0] == TENSION
    D = damage.damage_update(eigs, np.zeros(1), **p, lam=LAM, D_max=0.99)
    assert D[0] == pytest.approx(1 - LAM * SIGMA_T / (E * NU * 2 * SIGMA_C / E), abs=D_TOL)
    tensile = np.array([[0.0, 0.0, 10 * SIGMA_C / E]])
    strong = p | {"sigma_t": 1e3 * SIGMA_C}
    assert damage.failure_mode(tensile, **strong)[0] == SHEAR
    assert damage.damage_update(tensile, np.zeros(1), **strong, lam=LAM, D_max=0.99)[0] == 0.0


def test_update_is_monotone_and_capped():
    """D_new = max(D_old, trial) with trial clipped to [0, D_max]: exact."""
    eigs = np.zeros((3, 3))
    eigs[:, 2] = np.array([0.5, 1e3, 2.0]) * SIGMA_T / E
    D = damage.damage_update(eigs, np.array([0.5, 0.0, 0.97]), E, NU, SIGMA_T, SIGMA_C, PHI, LAM, 0.99)
    assert list(D) == [0.5, 0.99, 0.97]


@pytest.mark.parametrize("onset", ["strain", "stress"])
def test_onset_scale_is_where_the_damage_of_a_cell_starts(onset):
    """onset_scale s: damage_update(f ε, 0) is 0 for every f on a grid up to s (1 − 1e-9) and positive
    at s (1 + 1e-9) (the 1e-9 margins dwarf the ~1e-15 round-off of the ratios); a cell with s = inf
    is not damaged even at 1e6 ε. 4,000 random strain states and heterogeneous strengths; closed
    forms in uniaxial stress: s = σ_t/σ in tension, s = σ_c/|σ| in compression (stress onset)."""
    rng = np.random.default_rng(7)
    n = 4000
    eps = rng.normal(size=(n, 3, 3)) * 1e-4
    eigs = np.linalg.eigvalsh(0.5 * (eps + eps.transpose(0, 2, 1)))
    p = {"E": rng.uniform(0.5, 2.0, n) * E, "nu": NU, "sigma_t": rng.uniform(0.5, 2.0, n) * SIGMA_T,
         "sigma_c": rng.uniform(0.5, 2.0, n) * SIGMA_C, "phi": PHI, "lam": LAM, "tension_onset": onset}
    s = damage.onset_scale(eigs, **p)
    finite = np.isfinite(s)
    assert 0.5 * n < finite.sum() < n

    def damaged(factor):
        return damage.damage_update(eigs * np.asarray(factor)[..., None], np.zeros(n), **p, D_max=0.99) > 0

    assert np.all(damaged(np.where(finite, s * (1 + 1e-9), 1.0))[finite])
    for f in np.linspace(0.05, 1 - 1e-9, 40):
        assert not np.any(damaged(np.where(finite, s * f, 1.0))[finite])
    assert not np.any(damaged(np.full(n, 1e6))[~finite])
    if onset == "stress":
        sigma = 0.3 * SIGMA_T
        uniaxial = principal_strains_of([[sigma, 0.0, 0.0], [-sigma, 0.0, 0.0]])
        q = {"E": E, "nu": NU, "sigma_t": SIGMA_T, "sigma_c": SIGMA_C, "phi": PHI, "lam": LAM}
        np.testing.assert_allclose(damage.onset_scale(uniaxial, **q, tension_onset="stress"),
                                   [SIGMA_T / sigma, SIGMA_C / sigma], rtol=1e-12)


def test_crack_normals():
    """Random principal frames: tension normal = ± most tensile direction e3; shear normal at α = 45° −
    φ/2 from e3 and 90° − α from e1, normal to e2 (unit vectors: 1e-12)."""
    rng = np.random.default_rng(3)
    q, _ = np.linalg.qr(rng.normal(size=(20, 3, 3)))
    eigs = np.tile([-3.0, -1.0, 0.5], (20, 1))
    eps = np.einsum("nij,nj,nkj->nik", q, eigs, q)
    _, vectors = np.linalg.eigh(eps)
    for mode, phi in ((TENSION, 30.0), (SHEAR, 30.0), (SHEAR, 0.0)):
        n = damage.crack_normals(vectors, np.full(20, mode, dtype=np.int8), phi)
        e1, e2, e3 = (q[:, :, k] for k in range(3))
        dot = lambda a, b: np.abs(np.einsum("ni,ni->n", a, b))  # noqa: E731
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
        alpha = math.radians(45 - phi / 2) if mode == SHEAR else 0.0
        np.testing.assert_allclose(dot(n, e3), math.cos(alpha), atol=1e-12)
        np.testing.assert_allclose(dot(n, e1), math.sin(alpha), atol=1e-12)
        np.testing.assert_allclose(dot(n, e2), 0.0, atol=1e-12)


@pytest.mark.parametrize(("field", "value"), [
    ("E", 0.0), ("nu", 0.5), ("nu", -0.1), ("sigma_t", 0.0), ("sigma_c", -1.0), ("phi", 90.0), ("phi", -1.0),
    ("lam", 0.0), ("lam", 1.5), ("D_max", 1.0), ("D_max", -0.1), ("D_c", 0.0), ("tension_onset", "both"),
    ("E", math.nan),
])
def test_parameters_are_checked(field, value):
    with pytest.raises(ParameterError, match=field):
        Damage(params(**{field: value}))


def test_field_parameters_are_checked(comm):
    """A DG0 field is checked by its global minimum and maximum (collective)."""
    domain = box_mesh(comm, LENGTHS, (2, 2, 3))
    weak = weibull_field(domain, SIGMA_C, 3.0, seed=1)
    weak.x.array[:] -= 2 * comm.allreduce(float(weak.x.array.max()), op=MPI.MAX)
    with pytest.raises(ParameterError, match="sigma_c"):
        Damage(params(sigma_c=weak))
    Damage(params(sigma_c=weibull_field(domain, SIGMA_C, 3.0, seed=1)))


# ---------------------------------------------------------------- box scenes


CASES = {   # name: (sign of the axial strain, tension onset, onset stress S)
    "tension": (1.0, "strain", SIGMA_T),
    "compression-mohr-coulomb": (-1.0, "stress", SIGMA_C),
    "compression-lateral-tension": (-1.0, "strain", SIGMA_T / NU),
}


@pytest.mark.parametrize("case", CASES)
def test_uniaxial_box_closed_forms(comm, case):
    """Uniaxial stress through Scene + LoadStepper, 20 fixed steps to 12 S/E: the elastic part, the
    onset between the two samples around E ε = S, the residual λS and the D_max branch hold to 1e-10
    relative (reaction / area; D to 1e-12), and every step needs at most one re-solve (D is uniform)."""
    sign, onset_rule, S = CASES[case]
    law = Damage(params(tension_onset=onset_rule))
    total_strain = 12 * S / E
    scene = box_scene(comm, law, sign * total_strain * LENGTHS[2])
    history = []
    LoadStepper(scene, fixed_steps(20),
                on_step=lambda r: history.append((r, scene.reactions()[0], owned_damage(law).copy()))).run()
    assert len(history) == 20
    for record, reaction, D in history:
        strain = record.fraction * total_strain
        stress, D_exact = uniaxial_closed_form(strain, S)
        assert sign * reaction == pytest.approx(stress, rel=REL), f"strain {strain:g}"
        np.testing.assert_allclose(D, D_exact, rtol=0, atol=D_TOL)
        assert record.post_step_passes <= 1
    onset_steps = [i for i, (_, _, D) in enumerate(history) if D.size and D.max() > 0]
    # the onset strain S/E lies between the first (0.6 S/E) and the second step (1.2 S/E)
    assert comm.allreduce(onset_steps[0] if onset_steps else 99, op=MPI.MIN) == 1
    critical = law.cells_at_critical()
    assert len(critical.cells) == compat.owned_cells(scene.domain)   # D = D_max ≥ D_c everywhere
    n_z = np.abs(critical.normals[:, 2])
    expected = {"tension": 1.0, "compression-mohr-coulomb": math.sin(math.radians(45 - PHI / 2)),
                "compression-lateral-tension": 0.0}[case]
    np.testing.assert_allclose(n_z, expected, atol=1e-10)
    assert set(critical.modes) <= {SHEAR if case == "compression-mohr-coulomb" else TENSION}


class OnPath:
    """A scene whose load follows path(fraction) (the stepper's Problem; fixed steps, no rollback)."""

    def __init__(self, scene, path):
        self.scene, self.follow, self.fraction = scene, path, 0.0
        self.u, self.solver, self.hooks, self.stateful = scene.u, scene.solver, scene.hooks, scene.stateful
        self.path = self.events = None
        self.predictable = False        # the load follows path(fraction), not linear in the fraction

    def set_load(self, fraction):
        self.fraction = fraction
        self.scene.set_load(self.follow(fraction))

    def load_fraction(self):
        return self.fraction

    def work(self):
        return None


def test_damage_never_decreases_on_load_unload(comm):
    """Heterogeneous σ_t (Weibull a = 3) on a 3×3×4-node box: tension to the mean onset strain (about
    half the cells fail), unloading to 0, compression, unloading. D is non-decreasing at every step
    and unchanged while unloading (exact: the max with the committed value), and at zero load the
    reaction vanishes (damage leaves no permanent strain; 1e-9 of the peak force, above the Newton
    tolerance)."""
    domain = box_mesh(comm, LENGTHS, (3, 3, 4))
    law = Damage(params(sigma_t=weibull_field(domain, SIGMA_T, 3.0, seed=11), tension_onset="stress"))
    scene = Scene(domain, law, rollers(), [Displacement(Face("zmax"), 2, SIGMA_T / E * LENGTHS[2])],
                  solver_options=SolverOptions(atol=1e-12 * SIGMA_C))
    knots = ([0.0, 0.4, 0.6, 0.8, 1.0], [0.0, 1.0, 0.0, -1.0, 0.0])
    path = lambda f: float(np.interp(f, *knots))  # noqa: E731
    history = []
    LoadStepper(OnPath(scene, path), fixed_steps(20),
                on_step=lambda r: history.append((path(r.fraction), scene.reactions()[0],
                                                  owned_damage(law).copy()))).run()
    assert len(history) == 20
    damaged = comm.allreduce(int(np.count_nonzero(history[-1][2])))
    assert 0 < damaged < domain.topology.index_map(3).size_global   # a partly damaged specimen
    for (l0, _, before), (l1, _, after) in zip(history, history[1:], strict=False):
        assert np.all(after >= before)
        if abs(l1) < abs(l0) and l0 * l1 >= 0:   # unloading
            np.testing.assert_array_equal(after, before)
    peak = max(abs(r) for _, r, _ in history)
    for load, reaction, _ in history:
        if abs(load) < 1e-12:
            assert abs(reaction) <= 1e-9 * peak


@pytest.mark.parametrize("change_tol", [Damage.CHANGE_TOL, 1.0])
def test_change_tolerance_decides_the_re_solves(comm, change_tol):
    """The heterogeneous box of the test above, loaded in tension to its mean onset strain in 10 steps:
    with the default change tolerance the damage of cells already damaged rises in the commit after
    a solve, and some step re-solves its load; with change_tol = 1 no commit counts a change (D lies
    in [0, 1], so no rise exceeds 1) and no step re-solves, while the damage still rises (it is applied,
    only not re-solved)."""
    domain = box_mesh(comm, LENGTHS, (3, 3, 4))
    law = Damage(params(sigma_t=weibull_field(domain, SIGMA_T, 3.0, seed=11), tension_onset="stress"),
                 change_tol=change_tol)
    scene = Scene(domain, law, rollers(), [Displacement(Face("zmax"), 2, SIGMA_T / E * LENGTHS[2])],
                  solver_options=SolverOptions(atol=1e-12 * SIGMA_C))
    report = LoadStepper(scene, fixed_steps(10)).run()
    assert report.completed
    passes = [r.post_step_passes for r in report.records]
    assert comm.allreduce(int(np.count_nonzero(owned_damage(law))), op=MPI.SUM) > 0
    if change_tol == 1.0:
        assert passes == [0] * 10
    else:
        assert max(passes) > 0


def test_full_damage_still_solves(comm):
    """D = D_max in every cell: Newton converges and the reaction is (1 − D_max) × the elastic one
    (homogeneous, exact: 1e-10 relative)."""
    law = Damage(params())
    total = 0.5 * SIGMA_T / E * LENGTHS[2]
    scene = box_scene(comm, law, total, nodes=(3, 3, 3))
    law.D.x.array[:] = law.params.D_max
    scene.set_load(1.0)
    result = scene.solver.solve()
    assert result.converged, result.reason_name
    assert scene.reactions()[0] == pytest.approx((1 - 0.99) * E * total / LENGTHS[2], rel=REL)


def test_accept_bounds_newly_damaged_cells(comm):
    """max_new_damaged = 0 rejects every step in which cells start to damage (onset at load fraction
    1/2.2): the stepper cuts back to its minimum step and there accepts the state, flagged unstable
    (accept_at_min_step). Exactly one step damages the (uniform) box."""
    law = Damage(params(), max_new_damaged=0)
    scene = box_scene(comm, law, 2.2 * SIGMA_T / E * LENGTHS[2])
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.25, max_step=0.25, growth=1.0, min_step=0.1)).run()
    assert report.completed
    assert sum(r.cutbacks for r in report.records) >= 1
    (step,) = report.unstable_steps
    record = report.records[step - 1]
    assert record.increment == pytest.approx(0.1) and record.fraction > 1 / 2.2 > record.fraction - 0.1


def test_event_control_starts_the_weakest_cells_at_their_onset(comm):
    """Event control (--control dissipation of a law with events) on a box in uniaxial stress, σ_t a DG0
    field rising with the cell centroid's height, σ_t = S (1 + z_c / 4), stress onset. Until the first
    onset the box is linear, σ = E U λ / L in every cell, so the first damage is at
    λ* = min σ_t L / (E U) exactly. Steps of 0.1 with λ* = 0.43: step 5 passes the onset and goes back
    to it (one scaling of a linear response: λ* to the Newton rtol, asserted to 1e-8), and it starts
    exactly the cells with σ_t ≤ (1 + event_group) min σ_t — the lowest tets of the bottom layer; the
    next tets up are 3 % stronger, so the group of 1 % holds those alone."""
    domain = box_mesh(comm, LENGTHS, (3, 3, 5))
    strength = fem.Function(compat.dg0_space(domain))
    strength.interpolate(lambda x: SIGMA_T * (1 + x[2] / 4))      # DG0: the value at the centroid
    law = Damage(params(sigma_t=strength, tension_onset="stress"))
    n = compat.owned_cells(domain)
    owned = strength.x.array[:n]
    weakest = comm.allreduce(float(owned.min()), op=MPI.MIN)
    lam_star = 0.43
    total = weakest * LENGTHS[2] / (E * lam_star)
    options = SolverOptions(atol=1e-12 * SIGMA_C)
    scene = Scene(domain, law, rollers(), [Displacement(Face("zmax"), 2, total)], solver_options=options)
    stepper = LoadStepper(scene, replace(fixed_steps(10), control="dissipation"))
    report = stepper.run(max_steps=5)
    assert [r.control for r in report.records] == ["load"] * 4 + ["event"]
    assert report.records[-1].fraction == pytest.approx(lam_star, rel=1e-8)
    group = owned <= (1 + law.event_group) * weakest
    started = owned_damage(law) > 0
    assert comm.allreduce(int(group.sum()), op=MPI.SUM) >= 1
    assert np.array_equal(started, group)


# ---------------------------------------------------------------- material-point driver


@pytest.mark.serial
@pytest.mark.parametrize("case", CASES)
def test_point_driver_closed_forms(case):
    """The point driver (same UFL stress and numpy damage_update as the scenes) on uniaxial stress,
    25 steps to ±12 S/E (no sample on a branch boundary): the closed form to 1e-10 relative."""
    sign, onset_rule, S = CASES[case]
    law = damage_point(params(tension_onset=onset_rule))
    result = drive(law, "uniaxial-stress", sign * 12 * S / E, 25)
    for strain, stress in zip(result["strain"], result["stress"], strict=True):
        expected = uniaxial_closed_form(abs(strain), S)[0]
        assert sign * stress == pytest.approx(expected, rel=REL, abs=1e-300), f"strain {strain:g}"
    assert law.state.value[0] == 0.99


@pytest.mark.serial
def test_point_cli_options():
    """The damage options reach the law: --lambda 0.5 --sigma-t 2e6 gives the residual 1e6 Pa."""
    args = parser().parse_args(["--model", "damage", "--E", "1e10", "--nu", "0.2", "--sigma-t", "2e6",
                                "--sigma-c", "3e7", "--phi", "20", "--lambda", "0.5", "--d-max", "0.9",
                                "--tension-onset", "stress"])
    law = MODELS["damage"](args)
    result = drive(law, "uniaxial-stress", 4e-4, 10)
    assert result["stress"][-1] == pytest.approx(0.5 * 2e6, rel=REL)
    assert {k: float(c.value) for k, c in law.constants.items()} == {
        "E": 1e10, "nu": 0.2, "sigma_t": 2e6, "sigma_c": 3e7, "phi": 20.0, "lam": 0.5, "D_max": 0.9}


def test_point_law_is_the_scene_law(comm):
    """A scene with constant parameters and the point driver at the same strain give the same stress
    (uniaxial tension at 3 ε_t0 after the onset: both λσ_t, 1e-10)."""
    law = damage_point(params())
    point = drive(law, "uniaxial-stress", 3 * SIGMA_T / E, 3)["stress"][-1]
    scene_law = Damage(params())
    scene = box_scene(comm, scene_law, 3 * SIGMA_T / E * LENGTHS[2])
    LoadStepper(scene, fixed_steps(3)).run()
    assert scene.reactions()[0] == pytest.approx(point, rel=REL)
