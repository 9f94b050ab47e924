"""Paths no other test walks: the load-control recovery that succeeds (explicit breaking, the secant
jump), VMIB unloading and reloading along the secant, the Coulomb sliding branch of the penalty contact,
a checkpoint left half-written by a kill, the VTX (.bp) outputs read back, and a restart on another
number of ranks.

The recovery scenes are the bar with a weak layer (cases/weak_layer_bar.py: 2×2×11 nodes, uniaxial
strain, a weak middle layer whose response snaps back) under displacement control. Its closed forms:

- every cell of a layer has the same strain (uniaxial strain is exact for P1), so the law's critical
  cells at the last converged state before the snap-back are the weak layer's (it peaks first);
- once the weak layer's bonds are broken, the bar has separated: every bond of the layer that
  stretches is past full softening, so the layer carries σ = f_min K_z ε_w (K_z = Σ w [k ξ_z⁴ +
  r (ξ_z² − ξ_z⁴)], the uniaxial-strain modulus of the rule's bond sum, docs/design.md §3) and the rest
  unloads: F = A f_min K_z u/h, up to the rest's compliance (L − h) f_min/h ≈ 1e-5 relative.

Everything runs serially and under mpirun -n 2 unless marked: `serial` tests start subprocesses,
`parallel` tests compare COMM_WORLD with COMM_SELF in one process.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
from dataclasses import replace

import numpy as np
import pytest
import ufl
from mpi4py import MPI

from cases import weak_layer_bar as bar
from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.cli import stepper_options
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials import vmib
from rockfrac_fx.point import vmib_point
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.stepping import LoadStepper, StepperOptions

P = vmib.VMIBParameters()


# ------------------------------------------------------------------ helpers: the bar and its cells


def bar_scene(comm, rule: str, max_new_broken: int | None = None, layers: int = 10):
    """The weak-layer bar of cases/weak_layer_bar.py under displacement control (50 nominal steps, the
    smallest 1/64 of one), and its stepper options."""
    argv = ["--layers", str(layers), "--rule", rule, "--steps", "50", "--control", "displacement",
            "--out", "unused"]
    if max_new_broken is not None:
        argv += ["--max-new-broken", str(max_new_broken)]
    args = bar.parser().parse_args(argv)
    return bar.build(args, comm), stepper_options(args), args


def weak_layer(scene, layers: int) -> np.ndarray:
    """Bool per local cell: its centroid lies in the weak layer (the closed form of the case's zone)."""
    h = bar.L / layers
    k = layers // 2
    z = compat.cell_vertex_coordinates(scene.domain).mean(axis=1)[:, 2]
    return (z > k * h) & (z < (k + 1) * h)


def gathered_keys(domain, local: np.ndarray) -> list[int]:
    """Sorted original indices of the owned cells in `local` (indices or a bool mask), on every rank."""
    n = compat.owned_cells(domain)
    local = np.asarray(local)
    if local.dtype == bool:
        local = np.flatnonzero(local[:n])
    local = local[local < n]
    keys = compat.original_cell_index(domain)[local]
    return sorted(int(k) for part in domain.comm.allgather(keys.tolist()) for k in part)


def cell_strains(scene, u: np.ndarray) -> np.ndarray:
    """(cells, 3, 3) small strain of each local cell of the P1 field with dof values `u`, computed in
    numpy from the vertex coordinates (independent of the UFL forms): ∇u = ΔU ΔX⁻¹ over the edges
    from the first vertex."""
    X = compat.cell_vertex_coordinates(scene.domain)
    dofs, bs = compat.cell_dofs(scene.space)
    U = u.reshape(-1, bs)[dofs]
    dX, dU = X[:, 1:] - X[:, :1], U[:, 1:] - U[:, :1]
    grad = np.linalg.solve(dX, dU).transpose(0, 2, 1)          # grad[c, i, j] = ∂u_i/∂x_j
    return 0.5 * (grad + grad.transpose(0, 2, 1))


def bond_stretches(eps: np.ndarray, rule, eps_t: np.ndarray, eps_c: np.ndarray, n: float) -> np.ndarray:
    """(cells, directions) normalised bond stretch κ = q^(1/n) of docs/design.md §3, in numpy:
    q = (|ε_n|/ε_b)ⁿ + (|γ|²/ε_b²)ⁿ, ε_n = ξ·ε·ξ, γ = εξ − ε_n ξ, ε_b = ε_t (ε_n ≥ 0) or ε_c."""
    xi = np.asarray(rule.directions)
    eps_xi = np.einsum("cij,dj->cdi", eps, xi)
    eps_n = np.einsum("cdi,di->cd", eps_xi, xi)
    gamma = eps_xi - eps_n[:, :, None] * xi[None]
    eps_b = np.where(eps_n >= 0, eps_t[:, None], eps_c[:, None])
    q = (np.abs(eps_n) / eps_b) ** n + (np.einsum("cdi,cdi->cd", gamma, gamma) / eps_b**2) ** n
    return q ** (1 / n)


def critical_cells(scene, args, u: np.ndarray) -> list[int]:
    """Original indices of the cells whose worst bond is at or past the single-bond peak κ_pk =
    (c n)^(−1/n) in the state `u`: what the law calls critical (docs/design.md §3, `force`)."""
    weak = weak_layer(scene, args.layers)
    scale = np.where(weak, args.weak_factor, 1.0)
    kappa = bond_stretches(cell_strains(scene, u), get_rule(args.rule), P.eps_t * scale, P.eps_c * scale, P.n)
    return gathered_keys(scene.domain, kappa.max(axis=1) >= vmib.peak_stretch(P.c, P.n))


def uniaxial_strain_modulus(rule_name: str) -> float:
    """K_z = ∂σ_zz/∂ε_zz of the bond sum with f = 1 under ε = s e_z⊗e_z: each bond adds
    w [k ξ_z⁴ + r (ξ_z² − ξ_z⁴)] (ε_n = s ξ_z², γ_z = s ξ_z (1 − ξ_z²)). For a rule exact to degree 4 it
    is λ + 2μ; for lebedev-6 (the axes only) the single z bond, 4π/3 k = E/(1 − 2ν)."""
    rule = get_rule(rule_name)
    k, r = vmib.bond_stiffness(P.E, P.nu)
    z2 = np.asarray(rule.directions)[:, 2] ** 2
    return float(np.sum(np.asarray(rule.weights) * (k * z2**2 + r * (z2 - z2**2))))


def separated_force(rule_name: str, args, fraction: float) -> float:
    """The bar's reaction once its weak layer is fully broken: F = A f_min K_z u/h (module docstring)."""
    u = fraction * args.max_strain * P.eps_t * bar.L
    return bar.SIDE**2 * P.f_min * uniaxial_strain_modulus(rule_name) * u / (bar.L / args.layers)


class Recorder:
    """Per step: the record, the displacement, the reaction and the residual norm of the accepted state;
    per call of the law's `force` (wrapped on the instance: the stepper calls it through the scene's
    combined hooks): the original indices of the cells whose history it changed."""

    def __init__(self, scene):
        self.scene = scene
        self.steps: list[tuple] = []
        self.forced: list[list[int]] = []
        history = scene.law.history
        kappa = scene.law.kappa_max.x.array
        m, n = history.m, history.n_owned
        force = history.force

        def recorded_force():
            before = kappa.reshape(-1, m)[:n].copy()
            count = force()
            changed = np.flatnonzero((kappa.reshape(-1, m)[:n] != before).any(axis=1))
            self.forced.append(gathered_keys(scene.domain, changed))
            return count

        history.force = recorded_force

    def __call__(self, record) -> None:
        s = self.scene
        self.steps.append((record, s.u.x.array.copy(), s.reactions()[0], s.solver.residual_norm()))

    def unstable(self) -> int:
        """The index (into `steps`) of the one step flagged unstable."""
        flagged = [i for i, (r, *_) in enumerate(self.steps) if r.unstable]
        assert len(flagged) == 1, [self.steps[i][0].note for i in flagged]
        return flagged[0]


def run_bar(comm, rule, max_new_broken=None, max_steps=30, **options):
    scene, defaults, args = bar_scene(comm, rule, max_new_broken)
    recorder = Recorder(scene)
    stepper = LoadStepper(scene, replace(defaults, **options), on_step=recorder)
    report = stepper.run(max_steps=max_steps)
    assert not report.failure, report.failure
    return scene, args, defaults, recorder, report


# ------------------------------------------------------------------ 1. the recovery that succeeds


def test_explicit_breaking_recovers_at_the_snap_back(comm):
    """The bar with the axis rule lebedev-6 (uniaxial strain stretches only the z bond: a chain of scalar
    bonds, whose broken layer keeps exactly f_min of its stiffness) and max_new_broken = 5, the weak
    layer's cell count. At the snap-back load control fails at its minimum step; `force` breaks the
    critical cells of the last converged state and the re-solve at the same load converges:

    - the cells broken are exactly those the law calls critical at the last converged state (worst
      bond stretch ≥ κ_pk, computed here in numpy from the nodal displacements), which are the weak
      layer's five (closed form: the layer peaks first), by original cell index on any number of ranks;
      one pass;
    - the step is flagged unstable, its note says so, and it reached the load it was aiming at: the
      last converged fraction + the minimum step (`_recover` re-solves at the target);
    - the accepted state is an equilibrium: the residual norm below 1e-9 of the peak reaction (Newton's
      rtol; measured ~1e-11) and the reaction is the separated bar's A f_min K_z u/h to 1e-4 (the rest's
      compliance neglected there is (L − h) f_min/h ≈ 1e-5; measured 1e-5)."""
    scene, args, options, rec, report = run_bar(comm, "lebedev-6", max_new_broken=5, max_steps=25)
    k = rec.unstable()
    record, _, force, residual = rec.steps[k]
    before = rec.steps[k - 1]
    assert report.unstable_steps == [record.step]
    assert "broke 5 critical cells explicitly (1 passes)" in record.note, record.note
    expected = critical_cells(scene, args, before[1])
    assert expected == gathered_keys(scene.domain, weak_layer(scene, args.layers))
    assert rec.forced == [expected]
    assert record.increment == pytest.approx(options.min_step, rel=1e-9)
    assert record.fraction == pytest.approx(before[0].fraction + options.min_step, rel=1e-12)
    peak = max(abs(f) for _, _, f, _ in rec.steps)
    assert residual <= 1e-9 * peak
    assert force == pytest.approx(separated_force("lebedev-6", args, record.fraction), rel=1e-4)


def test_secant_jump_recovers_at_the_snap_back(comm):
    """The bar with lebedev-14 (degree 5: isotropic in the linear limit, K_z = λ + 2μ) and no explicit
    breaking (max_forced_breaks = 0): at the snap-back the stepper jumps one max_step ahead with secant
    iterations, which converge. The step is flagged unstable, it says it jumped, and it reached the
    load its docstring names, the last converged fraction + max_step (to 1e-12: a sum of two floats);
    the accepted state is an equilibrium (residual below 1e-9 of the peak reaction: Newton's rtol;
    measured 3e-15) on the separated branch, F = A f_min K_z u/h to 1e-4 (module docstring; the
    stretched layer's oblique bonds have f < 1e-17 there)."""
    scene, args, options, rec, report = run_bar(comm, "lebedev-14", max_forced_breaks=0)
    k = rec.unstable()
    record, _, force, residual = rec.steps[k]
    before = rec.steps[k - 1][0]
    assert rec.forced == []
    assert f"jumped to load fraction {before.fraction + options.max_step:.6g}" in record.note, record.note
    assert record.fraction == pytest.approx(before.fraction + options.max_step, rel=1e-12, abs=0.0)
    peak = max(abs(f) for _, _, f, _ in rec.steps)
    assert residual <= 1e-9 * peak
    assert force == pytest.approx(separated_force("lebedev-14", args, record.fraction), rel=1e-4)


@pytest.mark.parallel
@pytest.mark.parametrize("rule, options", [("lebedev-6", {}), ("lebedev-14", {"max_forced_breaks": 0})],
                         ids=["break", "jump"])
def test_recoveries_are_the_same_on_all_ranks_and_one(comm, rule, options):
    """Both recoveries on COMM_WORLD and on COMM_SELF: the same step sequence (fractions to 1e-12), the
    same unstable step, the same cells broken (by original index), and the reactions equal to 1e-9 of
    the peak (LU on both; Newton's rtol 1e-9; measured 4e-15 after the jump)."""
    runs = [run_bar(c, rule, max_new_broken=5 if rule == "lebedev-6" else None, max_steps=25, **options)
            for c in (comm, MPI.COMM_SELF)]
    (_, _, _, rw, _), (_, _, _, rs, _) = runs
    assert len(rw.steps) == len(rs.steps)
    np.testing.assert_allclose([s[0].fraction for s in rw.steps], [s[0].fraction for s in rs.steps],
                               rtol=1e-12)
    assert rw.unstable() == rs.unstable()
    assert rw.forced == rs.forced
    peak = max(abs(f) for _, _, f, _ in rs.steps)
    np.testing.assert_allclose([s[2] for s in rw.steps], [s[2] for s in rs.steps], rtol=0, atol=1e-9 * peak)


@pytest.mark.xfail(strict=True, reason="BUG: LoadStepper._recover calls hooks.force() before resetting u "
                   "to the last converged state, so from the second pass on the cells are chosen in the "
                   "diverged Newton iterate of the failed re-solve (κ ~ 1e6 there), not in the last "
                   "converged state (StepHooks.force, docs/design.md §7): here it breaks a whole layer "
                   "(original cells 45–49) that was never past its peak")
def test_every_explicitly_broken_cell_was_critical_at_the_last_converged_state(comm):
    """The bar with lebedev-14 and max_new_broken = 5: the first pass breaks the weak layer and its
    re-solve at the same load does not converge (the layer's oblique bonds soften during it), so the
    stepper makes a second pass. Whatever it breaks must have been critical (worst bond ≥ κ_pk) in the
    last converged state, the one `force` is documented to choose in; with nothing critical left the
    pass breaks nothing and the stepper goes on to the jump."""
    scene, args, _, rec, report = run_bar(comm, "lebedev-14", max_new_broken=5, max_steps=25)
    k = rec.unstable()
    assert rec.forced, "no explicit breaking was attempted"
    critical = set(critical_cells(scene, args, rec.steps[k - 1][1]))
    assert critical == set(gathered_keys(scene.domain, weak_layer(scene, args.layers)))
    assert set().union(*map(set, rec.forced)) <= critical, rec.forced


@pytest.mark.xfail(strict=True, reason="BUG: BondHistory.force pre-selects each rank's candidates by local "
                   "cell order (stable argsort on the worst κ alone) and compares κ exactly, so cells "
                   "critical alike up to round-off (κ differs by 1 ulp, and differently on another "
                   "partition) are not chosen by original cell index: serially it breaks cell 26, on 2 "
                   "ranks cell 21, where the documented tie-break gives cell 0")
def test_forced_breaking_breaks_ties_by_original_index(comm):
    """A 3×3×3-node box at the homogeneous strain ε_zz = 2⁻¹³ (1.16 ε_t: every cell's z bond past the
    peak, all cells equally critical: their worst κ agree to 1e-15, measured 5e-16). `force` with
    max_new_broken = 3 must break the three cells of lowest original index (0, 1, 2), the documented
    tie-break that makes the choice the same on any number of ranks."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = vmib.VMIB(P, get_rule("lebedev-6"), max_new_broken=3)
    scene = Scene(domain, law, [Fixed(Face("zmin"))], [], name="ties")
    scene.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 2.0**-13 * x[2]]))
    history = law.history
    n = history.n_owned
    worst = history._trial()[:n].max(axis=1)
    spread = comm.allreduce(float(worst.max()), op=MPI.MAX) / comm.allreduce(float(worst.min()), op=MPI.MIN)
    assert worst.min() > history.peak and spread - 1 < 1e-15
    before = law.kappa_max.x.array.reshape(-1, history.m)[:n].copy()
    assert history.force() == 3
    changed = (law.kappa_max.x.array.reshape(-1, history.m)[:n] != before).any(axis=1)
    assert gathered_keys(domain, changed) == [0, 1, 2]


# ------------------------------------------------------------------ 2. VMIB unloading and reloading


def uniaxial_strain_box(comm, rule: str, total: float):
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = vmib.VMIB(P, get_rule(rule))
    rollers = [Fixed(Face(f"{axis}{end}"), (i,)) for i, axis in enumerate("xy") for end in ("min", "max")]
    return Scene(domain, law, [*rollers, Fixed(Face("zmin"), (2,))], [Displacement(Face("zmax"), 2, total)],
                 name="vmib_unload"), law


def test_vmib_unloads_and_reloads_along_the_secant(comm):
    """A homogeneous VMIB box (1 m cube, 3×3×3 nodes, lebedev-14) in uniaxial strain, loaded past the peak
    to s₁ = 1.75 ε_t (the stress falls from ≈ 1.45 ε_t on), unloaded to zero in 5 steps, reloaded to
    2.5 ε_t by the load stepper. P1 reproduces the homogeneous state exactly, so σ_zz = reaction/area:

    - loading: σ(s) is the material-point driver's (the same compiled law at one point) along the same
      strain path, to 1e-9 (Newton's rtol; measured 6e-12);
    - unloading and reloading below s₁: no bond passes its history, so no further damage: the cells'
      bond integrity Σ w f(κ_max)/4π stays what it was at s₁ to 1e-14, and κ_max to 1e-9 of its largest
      value (the bonds at zero strain — the lateral axes — hold κ ~ 1e-12 of round-off from the solve,
      which an unloading solve may raise by as much: measured 2e-12; Newton's rtol bounds it), and the
      stress is on the secant of the turning point, σ(s) = (s/s₁) σ(s₁) (bond forces linear in ε at
      fixed f), to 1e-9 of σ(s₁), also at zero strain (no residual stress);
    - reloading beyond s₁ every bond stretches past its history again (a proportional path), so the
      stress rejoins the envelope: the point driver loaded monotonically (no unloading) at the same
      strain, to 1e-9, and κ_max grows again."""
    s_total = 2.5 * P.eps_t
    scene, law = uniaxial_strain_box(comm, "lebedev-14", s_total)
    point = vmib_point(P, "lebedev-14")
    monotonic = vmib_point(P, "lebedev-14")

    def eps(s):
        e = np.zeros((3, 3))
        e[2, 2] = s
        return e

    def reference(law_point, s):
        sigma = law_point.stress(eps(s))[2, 2]
        law_point.commit(eps(s))
        return sigma

    loading = []
    options = StepperOptions(initial_step=0.1, max_step=0.1, min_step=0.1 / 64, growth=1.0)
    stepper = LoadStepper(scene, options, on_step=lambda r: loading.append((r.fraction * s_total,
                                                                             scene.reactions()[0])))
    report = stepper.run(max_steps=7)
    assert not report.failure and len(loading) == 7
    s1, sigma1 = loading[-1]
    assert s1 == pytest.approx(1.75 * P.eps_t, rel=1e-12)
    for s, sigma in loading:
        assert sigma == pytest.approx(reference(point, s), rel=1e-9)
        monotonic.commit(eps(s))
    assert sigma1 < max(sig for _, sig in loading) * 0.999         # past the peak: softening
    kappa1 = law.kappa_max.x.array.copy()
    integrity1 = law.history.integrity.x.array.copy()
    scale = comm.allreduce(float(np.abs(kappa1).max()), op=MPI.MAX)

    def below_the_turning_point(s, sigma):
        assert sigma == pytest.approx(s / s1 * sigma1, rel=0, abs=1e-9 * sigma1)
        assert sigma == pytest.approx(reference(point, s), rel=0, abs=1e-9 * sigma1)
        assert np.abs(law.kappa_max.x.array - kappa1).max() <= 1e-9 * scale
        assert np.abs(law.history.integrity.x.array - integrity1).max() <= 1e-14

    fraction1 = stepper.fraction
    for lam in np.linspace(fraction1, 0.0, 6)[1:]:
        scene.set_load(float(lam))
        assert scene.solver.solve().converged
        scene.hooks.commit()
        below_the_turning_point(lam * s_total, scene.reactions()[0])
    reloading = []
    again = LoadStepper(scene, options, on_step=lambda r: reloading.append((r.fraction * s_total,
                                                                            scene.reactions()[0],
                                                                            law.kappa_max.x.array.copy())))
    assert again.run().completed
    beyond = 0
    for s, sigma, kappa in reloading:
        if s <= s1 * (1 + 1e-12):
            below_the_turning_point(s, sigma)
            continue
        beyond += 1
        assert sigma == pytest.approx(reference(monotonic, s), rel=1e-9)
        assert comm.allreduce(float((kappa - kappa1).max()), op=MPI.MAX) > 0.01 * scale
    assert beyond == 3 and len(reloading) == 10
