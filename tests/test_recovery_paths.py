"""Paths no other test walks: the load-control recovery that succeeds (explicit breaking, the secant
jump), VMIB unloading and reloading along the secant, the Coulomb sliding branch of the penalty contact,
a checkpoint left half-written by a kill, the VTX (.bp) outputs read back, and a restart on another
number of ranks.

The recovery scenes are the bar with a weak layer (cases/weak_layer_bar.py: 2×2×11 nodes, uniaxial
strain, a weak middle layer whose response snaps back) under displacement control; the checkpoint and
restart tests run the same bar under its default dissipation control. Its closed forms:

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
from rockfrac_fx.run import TIMING_COLUMNS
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
        kappa = scene.law.bond_history.x.array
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
    bonds, whose broken layer keeps exactly f_min of its stiffness, so the re-solve after the break is
    all but linear; with lebedev-14 the layer's oblique bonds soften during it and whether its first
    pass converges is decided by round-off: see the second test below) and max_new_broken = 5, the weak
    layer's cell count. At the snap-back load control fails at its minimum step; `force` breaks the
    critical cells of the last converged state and the re-solve at the target load converges:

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
    expected = critical_cells(scene, args, before[1])
    assert expected == gathered_keys(scene.domain, weak_layer(scene, args.layers))
    assert rec.forced == [expected]
    assert report.unstable_steps == [record.step]
    assert "broke 5 critical cells explicitly (1 passes)" in record.note, record.note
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


def forced_at_homogeneous_strain(comm) -> list[int]:
    """A 3×3×3-node box at the homogeneous strain ε_zz = 2⁻¹³ (1.16 ε_t: every cell's z bond is past the
    peak, all cells equally critical: their worst κ agree to 1e-15, measured 5e-16); the original
    indices of the cells `force` breaks with max_new_broken = 3."""
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = vmib.VMIB(P, get_rule("lebedev-6"), max_new_broken=3)
    scene = Scene(domain, law, [Fixed(Face("zmin"))], [], name="ties")
    scene.u.interpolate(lambda x: np.vstack([0 * x[0], 0 * x[0], 2.0**-13 * x[2]]))
    history = law.history
    n = history.n_owned
    worst = history._trial()[:n].max(axis=1)
    largest = comm.allreduce(float(worst.max()), op=MPI.MAX)
    smallest = comm.allreduce(float(worst.min()), op=MPI.MIN)
    assert smallest > history.peak and largest / smallest - 1 < 1e-15
    before = law.bond_history.x.array.reshape(-1, history.m)[:n].copy()
    assert history.force() == 3
    return gathered_keys(domain, (law.bond_history.x.array.reshape(-1, history.m)[:n] != before).any(axis=1))


@pytest.mark.parallel
def test_forced_breaking_chooses_the_same_cells_on_any_number_of_ranks(comm):
    """`force` on a box whose cells are all equally critical (`forced_at_homogeneous_strain`): the cells
    it breaks, by original index, are the same on COMM_WORLD as on COMM_SELF (the documented promise of
    its tie-break by original cell index)."""
    assert forced_at_homogeneous_strain(comm) == forced_at_homogeneous_strain(MPI.COMM_SELF)


# ------------------------------------------------------------------ 2. VMIB unloading and reloading


def uniaxial_strain_box(comm, rule: str, total: float):
    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3))
    law = vmib.VMIB(P, get_rule(rule))
    rollers = [Fixed(Face(f"{axis}{end}"), (i,)) for i, axis in enumerate("xy") for end in ("min", "max")]
    return Scene(domain, law, [*rollers, Fixed(Face("zmin"), (2,))], [Displacement(Face("zmax"), 2, total)],
                 name="vmib_unload"), law


def test_vmib_unloads_and_reloads_along_the_secant(comm):
    """A homogeneous VMIB box (1 m cube, 3×3×3 nodes, lebedev-14) in uniaxial strain, loaded past the peak
    (≈ 1.4 ε_t) to s₁ = 1.6 ε_t in steps of 0.1 ε_t, unloaded to zero in 4 steps, reloaded to 2 ε_t by
    the load stepper (the homogeneous softening state stays the solution up to ≈ 2.25 ε_t on this mesh;
    beyond, the box localises). P1 reproduces the homogeneous state exactly, so σ_zz = reaction/area:

    - loading: σ(s) is the material-point driver's (the same compiled law at one point) along the same
      strain path, to 1e-9 (Newton's rtol; measured 6e-12);
    - unloading and reloading below s₁: no bond passes its history, so no further damage: the cells'
      bond integrity Σ w f(κ_max)/4π stays what it was at s₁ to 1e-12 (the reload re-reaches s₁ up to
      the solve's round-off, and f moves by |f'| times that: measured 4e-14), and κ_max to 1e-9 of its
      largest value (the bonds at zero strain — the lateral axes — hold κ ~ 1e-12 of round-off from the
      solve, which an unloading solve may raise by as much: measured 2e-12; Newton's rtol bounds it), the
      stress is on the secant of the turning point, σ(s) = (s/s₁) σ(s₁) (bond forces linear in ε at
      fixed f), to 1e-9 of σ(s₁), also at zero strain (no residual stress), and it is the point driver's
      taken along the same load-unload-reload path;
    - reloading beyond s₁ every bond stretches past its history again (a proportional path), so the
      stress rejoins the envelope: the point driver loaded monotonically (no unloading) at the same
      strain, to 1e-9, and κ_max grows again (by > 1 % of its largest value at 2 ε_t)."""
    s_total = 2.0 * P.eps_t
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

    def history():
        return law.bond_history.x.array.copy(), law.history.integrity.x.array.copy()

    loading = []
    options = StepperOptions(initial_step=0.05, max_step=0.05, min_step=0.05 / 64, growth=1.0)
    stepper = LoadStepper(scene, options, on_step=lambda r: loading.append((r.fraction * s_total,
                                                                             scene.reactions()[0])))
    report = stepper.run(max_steps=16)
    assert not report.failure and len(loading) == 16
    s1, sigma1 = loading[-1]
    assert s1 == pytest.approx(1.6 * P.eps_t, rel=1e-12)
    for s, sigma in loading:
        assert sigma == pytest.approx(reference(point, s), rel=1e-9)
        monotonic.commit(eps(s))
    assert sigma1 < 0.99 * max(sig for _, sig in loading)         # past the peak: softening
    kappa1, integrity1 = history()
    scale = comm.allreduce(float(np.abs(kappa1).max()), op=MPI.MAX)

    def below_the_turning_point(s, sigma, kappa, integrity):
        assert sigma == pytest.approx(s / s1 * sigma1, rel=0, abs=1e-9 * sigma1)
        assert sigma == pytest.approx(reference(point, s), rel=0, abs=1e-9 * sigma1)
        assert np.abs(kappa - kappa1).max() <= 1e-9 * scale
        assert np.abs(integrity - integrity1).max() <= 1e-12

    for lam in np.linspace(stepper.fraction, 0.0, 5)[1:]:
        scene.set_load(float(lam))
        assert scene.solver.solve().converged
        scene.hooks.commit()
        below_the_turning_point(lam * s_total, scene.reactions()[0], *history())
    reloading = []
    again = LoadStepper(scene, options, on_step=lambda r: reloading.append(
        (r.fraction * s_total, scene.reactions()[0], *history())))
    assert again.run().completed
    beyond = 0
    for s, sigma, kappa, integrity in reloading:
        if s <= s1 * (1 + 1e-12):
            below_the_turning_point(s, sigma, kappa, integrity)
            continue
        beyond += 1
        assert sigma == pytest.approx(reference(monotonic, s), rel=1e-9)
    assert beyond == 4 and len(reloading) == 20
    assert comm.allreduce(float((reloading[-1][2] - kappa1).max()), op=MPI.MAX) > 0.01 * scale


# ------------------------------------------------------------------ 3. Coulomb sliding of a closed cut

SHEAR_E, SHEAR_NU, NORMAL_DISPLACEMENT, MU = 30.5e9, 0.2, 1e-5, 0.3


def direct_shear(comm, ratio: float, contact):
    """A direct shear test: unit cube (3×3×6 nodes) cut across its whole section by a horizontal flaw
    at z = 0.5 (mid-layer: the layer 0.4 < z < 0.6 is cut, every section in the plane), linear elastic
    bulk, bottom clamped, the y faces on rollers, the x faces free; the top face pushed down by 1e-5 m
    and sheared along +x by `ratio` × that, both in proportion to the load fraction (two steps)."""
    from rockfrac_fx.epm.flaws import rectangle
    from rockfrac_fx.epm.method import ElementPartition
    from rockfrac_fx.materials.elastic import Elastic

    domain = box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 6))
    flaw = rectangle((0.5, 0.5, 0.5), (0, 0, 1), (1, 0, 0), 0.6, 0.6, name="through")
    epm = ElementPartition(domain, contact, flaws=[flaw], grow=False)
    fixed = [Fixed(Face("zmin")), Fixed(Face("ymin"), (1,)), Fixed(Face("ymax"), (1,))]
    driven = [Displacement(Face("zmax"), 2, -NORMAL_DISPLACEMENT),
              Displacement(Face("zmax"), 0, ratio * NORMAL_DISPLACEMENT)]
    scene = Scene(domain, Elastic(SHEAR_E, SHEAR_NU), fixed, driven, epm=epm, name="direct_shear")
    report = LoadStepper(scene, StepperOptions(initial_step=0.5, max_step=0.5)).run()
    assert report.completed, report.failure
    assert epm.cells.count() == 20 and epm.cells.area() == pytest.approx(1.0, rel=1e-12)
    return scene, epm


def crack_forces(scene, epm) -> dict:
    """What crosses the crack: N = Σ A_c t_n and T = Σ A_c t_t (x, y), assembled from the tractions; and
    the virtual work of the contact and of the cut cells' residual bulk on the fields w = e_x and e_z
    above the layer, 0 below, linear across it (its jump across every cut cell is e_a: the gap vector's
    z component is the layer's 0.2). Equilibrium of the part above the crack: the top face's reaction
    is the sum of the two, R_a = contact_a + bulk_a. Per cut cell: t_n, |t_t|, (K_n/h)|w_t|, w_t,x/|w_t|
    and g."""
    from dolfinx import fem

    from rockfrac_fx.epm.contact import contact_tractions, gap

    cells, comm = epm.cells, scene.domain.comm
    t_n, t_t = contact_tractions(scene.u, cells, epm.K_n, epm.K_s, epm.h, epm.friction)
    _, g, w_t = gap(scene.u, cells)

    def total(expr):
        return compat.assemble_scalar(compat.form(cells.weight * expr * scene.dx), comm)

    out = {"N": total(t_n), "Tx": total(t_t[0]), "Ty": total(t_t[1])}
    for axis, name in ((0, "x"), (2, "z")):
        w = fem.Function(scene.space)
        w.interpolate(lambda x, a=axis: np.vstack([np.clip((x[2] - 0.4) / 0.2, 0.0, 1.0) * (i == a)
                                                   for i in range(3)]))
        out["contact_" + name] = compat.assemble_scalar(compat.form(epm.residual(scene.u, w, scene.dx)), comm)
        bulk = ufl.inner(epm.bulk_factor() * scene.material.stress, ufl.sym(ufl.grad(w))) * scene.dx
        out["bulk_" + name] = compat.assemble_scalar(compat.form(bulk), comm)
    space = compat.dg0_space(scene.domain)
    slip = ufl.sqrt(ufl.dot(w_t, w_t))
    for name, expr in (("t_n", t_n), ("t_t", ufl.sqrt(ufl.dot(t_t, t_t))), ("stick", epm.K_n / epm.h * slip),
                       ("along_x", w_t[0] / (slip + 1e-300)), ("g", g)):
        f = fem.Function(space)
        f.interpolate(compat.expression(expr, space))
        out[name] = f.x.array[cells.partition.cells]
    return out


def all_cells(comm, values: np.ndarray, op) -> float:
    return comm.allreduce(float(op(values)) if len(values) else (math.inf if op is np.min else -math.inf),
                          op=MPI.MIN if op is np.min else MPI.MAX)


def test_closed_cut_slides_at_mu_sigma_n_beyond_the_friction_cap(comm):
    """Direct shear across a closed, fully cut plane with Coulomb friction μ = 0.3, shear displacement 3×
    the normal one. The stick response (the same scene with an elastic interface K_s = K_n, which is
    the stick branch without the cap, an independent solve) would transmit a shear T > μN (measured
    1.07 N): the demand is beyond the cap. With the cap:

    - every cut cell is closed (g < 0) and slides: (K_n/h)|w_t| > μ t_n, the cap active, with the slip
      along +x (w_t,x/|w_t| > 1 − 1e-9), so cell by cell |t_t| = μ t_n (1e-12: the same UFL value) and
      the transmitted shear force is T_x = μ N exactly (1e-12 relative; T_y = 0 to 1e-12 N);
    - equilibrium of the part above the crack (a free body: the x faces are free): the top face's
      reactions are what crosses the crack, R_x = T_x + B_x and R_z = −N + B_z (virtual work; to 1e-8 of
      |R_z|, Newton's rtol), the residual bulk of the cut layer (1e-6) carrying B < 1e-4 of it, so the
      mean shear traction on the crack is μ σ_n with σ_n = N/A (A = 1 m²) to 1e-4."""
    from rockfrac_fx.epm.contact import ContactParameters

    scene, epm = direct_shear(comm, 3.0, ContactParameters(friction=MU))
    f = crack_forces(scene, epm)
    R_z, R_x = scene.reactions()
    assert all_cells(comm, f["g"], np.max) < 0.0 and all_cells(comm, f["t_n"], np.min) > 0.0
    assert all_cells(comm, f["stick"] - MU * f["t_n"], np.min) > 0.0
    assert all_cells(comm, f["along_x"], np.min) > 1 - 1e-9
    assert all_cells(comm, np.abs(f["t_t"] - MU * f["t_n"]) / f["t_n"], np.max) < 1e-12
    assert f["Tx"] == pytest.approx(MU * f["N"], rel=1e-12) and abs(f["Ty"]) < 1e-12 * f["N"]
    assert f["contact_x"] == pytest.approx(f["Tx"], rel=1e-12)
    assert f["contact_z"] == pytest.approx(-f["N"], rel=1e-12)
    assert R_x == pytest.approx(f["contact_x"] + f["bulk_x"], rel=0, abs=1e-8 * abs(R_z))
    assert R_z == pytest.approx(f["contact_z"] + f["bulk_z"], rel=0, abs=1e-8 * abs(R_z))
    assert max(abs(f["bulk_x"]), abs(f["bulk_z"])) < 1e-4 * abs(R_z)
    assert R_x / 1.0 == pytest.approx(MU * (-R_z) / 1.0, rel=1e-4)
    stuck, stuck_epm = direct_shear(comm, 3.0, ContactParameters(K_s=ContactParameters().K_n))
    demand = crack_forces(stuck, stuck_epm)
    assert demand["Tx"] > 2 * MU * demand["N"]
    assert R_x < stuck.reactions()[1]


def test_closed_cut_sticks_below_the_friction_cap(comm):
    """The same direct shear with a shear displacement 0.1× the normal one: the shear the interface is
    asked to carry stays below μ σ_n in every cell, so it sticks and transmits the applied shear:

    - every cut cell is closed and stuck, (K_n/h)|w_t| < μ t_n (the stick penalty, not the cap, sets t_t);
    - the state is that of the elastic interface (K_s = K_n, no cap: the stick branch exactly), solved
      independently: both reactions equal to 1e-9 (two Newton solves of the same equations);
    - the crack transmits the applied shear: R_x = T_x + B_x to 1e-8 of |R_z| (equilibrium of the part
      above it), with T_x < μ N (measured 0.037 N)."""
    from rockfrac_fx.epm.contact import ContactParameters

    scene, epm = direct_shear(comm, 0.1, ContactParameters(friction=MU))
    f = crack_forces(scene, epm)
    R_z, R_x = scene.reactions()
    assert all_cells(comm, f["g"], np.max) < 0.0
    assert all_cells(comm, f["stick"] - MU * f["t_n"], np.max) < 0.0
    elastic, _ = direct_shear(comm, 0.1, ContactParameters(K_s=ContactParameters().K_n))
    np.testing.assert_allclose(scene.reactions(), elastic.reactions(), rtol=1e-9)
    assert R_x == pytest.approx(f["contact_x"] + f["bulk_x"], rel=0, abs=1e-8 * abs(R_z))
    assert f["contact_x"] == pytest.approx(f["Tx"], rel=1e-12)
    assert 0.0 < f["Tx"] < MU * f["N"]


# ------------------------------------------------------------------ the bar through Run (a script too)

BAR_ARGS = ["--layers", "10", "--rule", "lebedev-14", "--steps", "50"]   # dissipation control (default)
KILL_IN_CHECKPOINT = "ROCKFRAC_TEST_KILL_IN_CHECKPOINT"


def bar_run(argv: list[str], max_steps: int | None = None) -> int:
    """cases/weak_layer_bar.py's scene run through `Run` with the case's options, the reaction as an
    observable and no figures (run_case would render PNGs): the real checkpoint, restart and output
    paths. With ROCKFRAC_TEST_KILL_IN_CHECKPOINT=N the process kills itself with SIGKILL in the middle
    of writing the checkpoint of step N, its npz half written under the temporary name (a crash, for the
    test only). Also the script's entry point: python3 tests/test_recovery_paths.py ARGS."""
    import os

    from rockfrac_fx.run import Run

    kill = int(os.environ.get(KILL_IN_CHECKPOINT, "0"))
    if kill:
        import io
        import signal

        from rockfrac_fx import checkpoint

        savez = checkpoint.np.savez

        def half_then_kill(f, **arrays):
            if os.path.basename(f.name) == f"state-{kill:06d}.npz.tmp":
                buffer = io.BytesIO()
                savez(buffer, **arrays)
                data = buffer.getvalue()
                f.write(data[: len(data) // 2])
                f.flush()
                os.fsync(f.fileno())
                os.kill(os.getpid(), signal.SIGKILL)
            savez(f, **arrays)

        checkpoint.np.savez = half_then_kill
    args = bar.parser().parse_args(argv)
    scene = bar.build(args)
    run = Run(scene, args.out, stepper_options(args, path=True), fields=[scene.u, scene.material.output],
              observables={"force": lambda: scene.reactions()[0]},
              parameters=vars(args) | scene.material.parameters, load_scale=scene.total_load,
              checkpoint_every=args.checkpoint_every, restart=args.restart)
    return run.execute(max_steps=max_steps)


def launch(out, *args: str, ranks: int = 1, env: dict | None = None):
    """This file as a script (`bar_run`) in a subprocess, directly or under mpirun -n `ranks`."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    environment = dict(os.environ, PYTHONPATH=f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    environment.pop(KILL_IN_CHECKPOINT, None)
    environment |= env or {}
    # this pytest process may be an MPI singleton: do not hand its PMIx identity to the new job
    for key in [k for k in environment if k.startswith(("PMIX_", "OMPI_COMM_WORLD"))]:
        environment.pop(key)
    launcher = [] if ranks == 1 else [shutil.which("mpirun") or "mpirun", "-n", str(ranks)]
    cmd = [*launcher, sys.executable, __file__, *BAR_ARGS, "--out", str(out), *args]
    return subprocess.run(cmd, cwd=root, env=environment, capture_output=True, text=True, timeout=600)


def history(out) -> list[dict]:
    import csv

    with open(out / "history.csv", newline="") as f:
        return list(csv.DictReader(f))


REAL = ("load", "lambda", "increment", "dissipation_step", "dissipation_total", "force")


def assert_same_rows(reference: list[dict], rows: list[dict], atol: dict[str, float],
                     ignore: tuple[str, ...] = ()) -> None:
    """The same steps with the same integers and words, every real column within its absolute tolerance
    (the timing columns and the `ignore` columns excepted)."""
    assert [r["step"] for r in rows] == [r["step"] for r in reference]
    for a, b in zip(reference, rows, strict=True):
        for key in a.keys() - {*TIMING_COLUMNS, *ignore}:
            if key in REAL:
                assert float(b[key]) == pytest.approx(float(a[key]), rel=0, abs=atol[key]), (a["step"], key)
            else:
                assert a[key] == b[key], (a["step"], key)


@pytest.fixture(scope="module")
def bar_reference(tmp_path_factory):
    """The uninterrupted 1-rank run of the bar (in this process: the serial pass)."""
    out = tmp_path_factory.mktemp("bar_reference")
    assert bar_run([*BAR_ARGS, "--out", str(out)]) == 0
    rows = history(out)
    peak = max(abs(float(r["force"])) for r in rows)
    return out, rows, peak


def tolerances(rows: list[dict], peak: float, rel: float) -> dict[str, float]:
    """rel × each real column's scale: the peak force, the largest λ (load, increment), the total
    dissipation."""
    scale = {"force": peak, "dissipation_step": abs(float(rows[-1]["dissipation_total"])),
             "dissipation_total": abs(float(rows[-1]["dissipation_total"]))}
    for key in ("load", "lambda", "increment"):
        scale[key] = max(abs(float(r[key])) for r in rows)
    return {k: rel * v for k, v in scale.items()}


# ------------------------------------------------------------------ 4. a checkpoint half written


@pytest.mark.serial
def test_checkpoint_half_written_by_a_kill_is_ignored_on_restart(tmp_path, bar_reference):
    """The bar under dissipation control with a checkpoint every 5 steps, killed (SIGKILL) in the middle
    of writing the checkpoint of step 10: its npz is half written under the temporary name. The
    default tier has no such test (tests/test_checkpoint.py kills after a complete checkpoint; the stress
    tier's random kills plant a truncated `.tmp` when none was left). Then:

    - state.json still names the complete checkpoint of step 5, beside the truncated
      `state-000010.npz.tmp` (shorter than any complete npz: it is half of one);
    - the restart reads the checkpoint state.json names, resumes at step 5 and completes (exit 0);
    - it repeats the uninterrupted run step by step: the same steps, controls and iteration counts,
      every real column to 1e-12 of its scale (same rank count: the solves are reproducible from an
      exact checkpoint, docs/design.md §7; measured bit-identical);
    - the `.tmp` is gone: the resumed run's checkpoint of step 10 is written under the same temporary
      name (truncating it) and renamed into place, so the directory ends with the last checkpoint and
      state.json only."""
    reference_dir, reference, peak = bar_reference
    out = tmp_path / "killed"
    crash = launch(out, "--checkpoint-every", "5", env={KILL_IN_CHECKPOINT: "10"})
    assert crash.returncode == -9, crash.stderr[-2000:]
    ck = out / "checkpoint"
    files = sorted(p.name for p in ck.iterdir())
    assert files == ["state-000005.npz", "state-000010.npz.tmp", "state.json"], files
    from rockfrac_fx import checkpoint

    assert checkpoint.read_state(ck)["step"] == 5
    assert (ck / "state-000010.npz.tmp").stat().st_size < 0.75 * (ck / "state-000005.npz").stat().st_size
    assert len(history(out)) == 10
    assert bar_run([*BAR_ARGS, "--out", str(out), "--checkpoint-every", "5", "--restart", str(out)]) == 0
    rows = history(out)
    assert_same_rows(reference, rows, tolerances(reference, peak, 1e-12))
    last = 5 * (len(rows) // 5)
    assert sorted(p.name for p in ck.iterdir()) == [f"state-{last:06d}.npz", "state.json"]


# ------------------------------------------------------------------ 5. the .bp outputs read back


class Adios2:
    """A minimal reader of ADIOS2 BP files through the ADIOS2 C library (ctypes; the stack has the
    library that DOLFINx writes with, but no Python bindings): every step's blocks of a variable."""

    MODE_READ, MODE_SYNC, STEP_READ, STEP_OK = 2, 5, 2, 0    # adios2_c_types.h

    def __init__(self):
        import glob

        names = [ctypes.util.find_library(n) for n in ("adios2_c", "adios2_mpi_c")]
        for pattern in ("/usr/lib/*/libadios2*_c.so*", "/usr/local/lib*/libadios2*_c.so*"):
            names += sorted(glob.glob(pattern))
        names = [n for n in names if n and "_c_mpi" not in n]
        if not names:
            pytest.skip("no ADIOS2 C library (libadios2_c) to read the .bp files with (and the stack has no "
                        "adios2 Python module)")
        lib = self.lib = ctypes.CDLL(names[0])
        p, size, integer = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_int
        for name, restype, argtypes in (
                ("adios2_init_serial", p, []),
                ("adios2_declare_io", p, [p, ctypes.c_char_p]),
                ("adios2_open", p, [p, ctypes.c_char_p, integer]),
                ("adios2_begin_step", integer, [p, integer, ctypes.c_float, ctypes.POINTER(integer)]),
                ("adios2_end_step", integer, [p]),
                ("adios2_current_step", integer, [ctypes.POINTER(size), p]),
                ("adios2_inquire_variable", p, [p, ctypes.c_char_p]),
                ("adios2_inquire_blockinfo", ctypes.POINTER(_VarInfo), [p, p, size]),
                ("adios2_free_blockinfo", None, [ctypes.POINTER(_VarInfo)]),
                ("adios2_set_block_selection", integer, [p, size]),
                ("adios2_selection_size", integer, [ctypes.POINTER(size), p]),
                ("adios2_get", integer, [p, p, p, integer]),
                ("adios2_close", integer, [p]),
                ("adios2_finalize", integer, [p])):
            getattr(lib, name).restype = restype
            getattr(lib, name).argtypes = argtypes

    def read(self, path, names: tuple[str, ...]) -> list[dict[str, list[np.ndarray]]]:
        """Per step, {name: [block arrays (float64)]}."""
        lib = self.lib
        adios = lib.adios2_init_serial()
        io = lib.adios2_declare_io(adios, b"readback")
        engine = lib.adios2_open(io, str(path).encode(), self.MODE_READ)
        assert engine, f"ADIOS2 could not open {path}"
        steps, status = [], ctypes.c_int()
        try:
            while (lib.adios2_begin_step(engine, self.STEP_READ, 0.0, ctypes.byref(status)) == 0
                   and status.value == self.STEP_OK):
                step = ctypes.c_size_t()
                lib.adios2_current_step(ctypes.byref(step), engine)
                blocks = {}
                for name in names:
                    var = lib.adios2_inquire_variable(io, name.encode())
                    assert var, f"{path}: no variable {name!r}"
                    info = lib.adios2_inquire_blockinfo(engine, var, step.value)
                    count = info.contents.nblocks
                    lib.adios2_free_blockinfo(info)
                    blocks[name] = []
                    for b in range(count):
                        lib.adios2_set_block_selection(var, b)
                        size = ctypes.c_size_t()
                        lib.adios2_selection_size(ctypes.byref(size), var)
                        data = np.empty(size.value)
                        assert lib.adios2_get(engine, var, data.ctypes.data, self.MODE_SYNC) == 0
                        blocks[name].append(data)
                steps.append(blocks)
                lib.adios2_end_step(engine)
        finally:
            lib.adios2_close(engine)
            lib.adios2_finalize(adios)
        return steps


class _VarInfo(ctypes.Structure):
    """adios2_varinfo (adios2_c_types.h), the fields up to the block count."""

    _fields_ = [("Dims", ctypes.c_int), ("Shape", ctypes.POINTER(ctypes.c_size_t)),
                ("IsValue", ctypes.c_int), ("IsReverseDims", ctypes.c_int), ("nblocks", ctypes.c_size_t),
                ("BlocksInfo", ctypes.c_void_p)]


def test_displacement_bp_holds_the_closed_form_at_the_last_step(comm, shared_tmp):
    """A linear elastic box 1 × 1 × 2 m (3×3×4 nodes) on rollers (xmin, ymin, zmin) pulled along z by
    U = 1e-4 m in two steps through `Run`; displacement.bp read back with the ADIOS2 library: one
    time point per write (the initial state and each step, `step` = 0, 1, 2), one block per writing
    rank, and at the last step, at every node the file lists, the displacement is the homogeneous
    uniaxial stress state's, u = (−ν U x, −ν U y, U z)/L (P1 holds it exactly: 1e-12 of U, the solve's
    round-off), and bitwise the one in memory at the same node (ADIOS2 stores the doubles)."""
    from pathlib import Path

    from rockfrac_fx.materials.elastic import Elastic
    from rockfrac_fx.run import Run

    U, L, nu = 1e-4, 2.0, 0.2
    domain = box_mesh(comm, (1.0, 1.0, L), (3, 3, 4))
    rollers = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    scene = Scene(domain, Elastic(30.5e9, nu), rollers, [Displacement(Face("zmax"), 2, U)], name="bp")
    out = Path(shared_tmp) / "bp"
    run = Run(scene, out, StepperOptions(initial_step=0.5, max_step=0.5), fields=[scene.u], observables={},
              parameters={}, load_scale=U)
    assert run.execute() == 0
    def node(p) -> tuple:           # a node's key: its coordinates, which ranks tabulate to round-off
        return tuple(np.round(p, 9))

    x = scene.space.tabulate_dof_coordinates()
    local = list(zip(map(node, x), scene.u.x.array.reshape(-1, 3), strict=True))
    memory = {p: v for part in comm.allgather(local) for p, v in part}
    comm.barrier()
    if comm.rank != 0:
        return
    steps = Adios2().read(out / "displacement.bp", ("geometry", "displacement", "step"))
    assert [float(s["step"][0][0]) for s in steps] == [0.0, 1.0, 2.0]
    last = steps[-1]
    assert len(last["geometry"]) == len(last["displacement"]) == comm.size
    seen = set()
    for geometry, values in zip(last["geometry"], last["displacement"], strict=True):
        points, u = geometry.reshape(-1, 3), values.reshape(-1, 3)
        expected = np.column_stack([-nu * U * points[:, 0], -nu * U * points[:, 1], U * points[:, 2]]) / L
        np.testing.assert_allclose(u, expected, rtol=0, atol=1e-12 * U)
        for p, v in zip(map(node, points), u, strict=True):
            np.testing.assert_array_equal(v, memory[p])
            seen.add(p)
    assert seen == set(memory) and len(seen) == 3 * 3 * 4


# ------------------------------------------------------------------ 6. restart on another number of ranks


@pytest.mark.serial
def test_restart_on_two_ranks_continues_the_one_rank_run(tmp_path, bar_reference):
    """The bar under dissipation control, run on 1 rank to step 25 (past the peak at step 22: the weak
    layer softens, the rest unloads along its secant, so the bond history decides the path) with a
    checkpoint every 5 steps, then resumed from that checkpoint on 2 ranks (mpirun). docs/design.md §9:
    the checkpoint is keyed by original cell and input node indices, so any number of ranks may read
    it. Against the uninterrupted 1-rank run and the bar's closed form:

    - the resumed run accepts the checkpoint, says it restarts at step 25, completes and records 2
      ranks; the 25 rows it kept are the 1-rank run's (1e-12: the same solves on the same rank);
    - the two steps after the restart, which depend on nothing but the restored state, repeat the
      1-rank run: the same control and cut-backs, every real column to 1e-10 of its scale (the peak
      force, the largest λ, the total dissipation; measured 2e-13): a lost or misplaced history (κ_max,
      u, λ, Δτ) would change them at O(1). Newton's iteration counts are not compared: they depend on
      where the last residual falls against the tolerance, i.e. on round-off (measured 3 against 4 at
      the second step);
    - further on the two runs are the same path computed on two partitions, whose round-off changes
      an iteration count and with it the adaptive Δτ (measured from the fifth step after the restart),
      so they take different steps along the same branch (docs/design.md §7: only runs on the same
      ranks repeat each other bit for bit). Every state the 2-rank run reaches still lies on the bar's
      closed-form curve within 1 % (cases/weak_layer_bar.py `reference`, the material-point driver;
      the tolerance of tests/test_path_following.py), the last one excepted (a last step may overshoot
      past full separation, beyond the curve's range), and the run ends separated."""
    import json

    _, reference, peak = bar_reference
    out = tmp_path / "run"
    assert bar_run([*BAR_ARGS, "--out", str(out), "--checkpoint-every", "5"], max_steps=25) == 0
    assert len(history(out)) == 25
    resumed = launch(out, "--checkpoint-every", "5", "--restart", str(out), ranks=2)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert "restart: step 25" in resumed.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["end"] == "separated" and summary["ranks"] == 2
    rows = history(out)
    assert_same_rows(reference[:25], rows[:25], tolerances(reference, peak, 1e-12))
    assert_same_rows(reference[25:27], rows[25:27], tolerances(reference, peak, 1e-10),
                     ignore=("newton_iterations", "linear_iterations"))
    curve = bar.reference(bar.parser().parse_args(BAR_ARGS))
    distances = [curve.distance(float(r["load"]), float(r["force"])) for r in rows[25:-1]]
    assert max(distances) < 0.01, distances
    assert abs(float(rows[-1]["force"])) < 0.01 * peak


if __name__ == "__main__":
    import sys

    from rockfrac_fx.validate import run_cli

    run_cli(lambda: bar_run(sys.argv[1:]))
