"""VMIB law: linear limit, symmetry, frame invariance, single-bond peak, tangent, serial = parallel."""

import math

import numpy as np
import pytest
from mpi4py import MPI
from scipy.integrate import quad

from meshes.box import box_mesh
from rockfrac_fx import compat
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials import vmib
from rockfrac_fx.point import drive, vmib_point
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule, rule_names
from rockfrac_fx.stepping import LoadStepper, StepperOptions
from rockfrac_fx.validate import ParameterError

E = 30.5e9
PARAMS = vmib.VMIBParameters()


def isotropic_tangent(E, nu):
    lmbda, mu = E * nu / ((1 + nu) * (1 - 2 * nu)), E / (2 * (1 + nu))
    d = np.eye(3)
    return (lmbda * np.einsum("ij,kl->ijkl", d, d)
            + mu * (np.einsum("ik,jl->ijkl", d, d) + np.einsum("il,jk->ijkl", d, d)))


def sym_tangent(C):
    """Minor-symmetrised tangent (UFL differentiates w.r.t. a general tensor)."""
    return 0.5 * (C + C.transpose(0, 1, 3, 2))


@pytest.mark.serial
@pytest.mark.parametrize("rule", [r for r in rule_names() if get_rule(r).degree >= 4] + ["product-3x6"])
def test_linear_limit_is_isotropic_elasticity(rule):
    """With f = 1 the bond integral is exact for degree-4 integrands: C = λ I⊗I + 2μ I for every ν in
    [0, 0.249], to 1e-10 relative (round-off of summing ~100 terms of size E)."""
    law = vmib_point(PARAMS, rule, linear=True)
    for nu in (0.0, 0.1, 0.2, 0.249):
        law.constants["nu"].value = nu
        C = sym_tangent(law.tangent(np.zeros((3, 3))))
        np.testing.assert_allclose(C, isotropic_tangent(E, nu), rtol=0, atol=1e-10 * E)


@pytest.mark.serial
def test_linear_limit_fails_for_a_degree_3_rule():
    """Lebedev-6 integrates only degree 3: the same check must fail (the test above can fail)."""
    C = sym_tangent(vmib_point(PARAMS, "lebedev-6", linear=True).tangent(np.zeros((3, 3))))
    assert np.abs(C - isotropic_tangent(E, 0.2)).max() > 1e-3 * E


def test_high_poisson_is_rejected_unless_allowed():
    with pytest.raises(ParameterError, match="nu"):
        vmib.VMIBParameters(nu=0.3).check()
    vmib.VMIBParameters(nu=0.3, allow_high_poisson=True).check()


def random_strain(seed, scale):
    a = np.random.default_rng(seed).normal(size=(3, 3))
    return scale * (a + a.T) / 2


@pytest.mark.serial
def test_point_symmetry_and_frame_invariance():
    """σ(−ε) = −σ(ε) when ε_c = ε_t (f depends on |ε_n|, |γ|²); and rotating ε by a rotation of the
    rule's symmetry group (the octahedral group of Bažant–Oh and Lebedev rules) rotates σ. Both hold to
    round-off: 1e-12 relative to |σ|. A generic rotation must NOT be exact (the rule is finite)."""
    params = vmib.VMIBParameters(eps_c=PARAMS.eps_t)
    law = vmib_point(params, "bazant-oh-21", irreversible=False)
    eps = random_strain(1, 1.5 * PARAMS.eps_t)   # well into the nonlinear range
    sigma = law.stress(eps)
    scale = np.abs(sigma).max()
    assert np.abs(law.stress(-eps) + sigma).max() <= 1e-12 * scale
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])   # 90° about z: in the octahedral group
    assert np.abs(law.stress(R @ eps @ R.T) - R @ sigma @ R.T).max() <= 1e-12 * scale
    c, s = np.cos(0.3), np.sin(0.3)
    G = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    assert np.abs(law.stress(G @ eps @ G.T) - G @ sigma @ G.T).max() > 1e-9 * scale


@pytest.mark.serial
@pytest.mark.parametrize("sign", [1, -1])
def test_single_bond_peak_closed_form(sign):
    """One bond along x (rule product-1x2, weight 4π) under uniaxial strain: σ_xx = 4πk ε exp(−c(ε/ε_b)^n)
    peaks at ε_pk = (c n)^(−1/n) ε_b with σ_pk = 4πk ε_pk e^(−1/n). ε_b = ε_t in tension, ε_c in
    compression. With 400 steps the parabola-refined peak is within 1e-5 relative (its error is O(h²))."""
    params = vmib.VMIBParameters(f_min=0.0)   # the closed form has no residual integrity
    eps_b = params.eps_t if sign > 0 else params.eps_c
    law = vmib_point(params, "product-1x2")
    result = drive(law, "uniaxial-strain", sign * 3.5 * eps_b, 400)
    eps_pk = (PARAMS.c * PARAMS.n) ** (-1 / PARAMS.n) * eps_b
    k, _ = vmib.bond_stiffness(E, PARAMS.nu)
    assert result["peak"]["strain"] == pytest.approx(sign * eps_pk, rel=1e-5)
    assert result["peak"]["stress"] == pytest.approx(sign * 4 * np.pi * k * eps_pk * np.exp(-1 / PARAMS.n),
                                                     rel=1e-5)
    assert eps_pk / eps_b == pytest.approx(1.1362, abs=1e-4)   # docs/design.md §3


def tension_scene(comm, rule="lebedev-14", nodes=(3, 3, 5), irreversible=True, strain=1.9, params=PARAMS):
    """A 1×1×2 bar on rollers pulled along z to a mean strain `strain` × ε_t (uniaxial stress)."""
    domain = box_mesh(comm, (1.0, 1.0, 2.0), nodes)
    law = vmib.VMIB(params, get_rule(rule), irreversible=irreversible)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    driven = [Displacement(Face("zmax"), 2, 2.0 * strain * PARAMS.eps_t)]
    return Scene(domain, law, fixed, driven, name="vmib_tension"), law


@pytest.mark.parametrize("transition", [0.0, vmib.MAX_TRANSITION])
def test_tangent_matches_finite_difference(comm, transition):
    """J(u)·δ against the central difference (F(u+hδ) − F(u−hδ))/2h at a softening state
    (|ε| ≈ 1.3 ε_t, bonds past the peak), with h = 1e-4 |u|: the O(h²) truncation and round-off keep
    the relative error below 1e-6 for an exact tangent; a tangent missing f' would be off by O(1). With
    the widest ε_b transition (ε_n in (−ε_t, 0), where random strains of order ε_t put bonds) the
    tangent also carries ε_b's derivative, whose steepness (ε_c − ε_t)/(w ε_t) raises the truncation's
    constant (measured 1.1e-6 at h on 2 ranks, 2.7e-5 on 3, whose random state differs): there the
    test is the order, the error falling fourfold (to 10 %) with each halving of h, as for the switch;
    a tangent that missed a term would leave an error that does not fall."""
    scene, _ = tension_scene(comm, irreversible=False,
                             params=vmib.VMIBParameters(eps_b_transition=transition))
    scene.set_load(0.5)
    rng = np.random.default_rng(comm.rank)
    u = scene.u
    x = compat.petsc_vec(u)
    with x.localForm() as loc:
        loc.array[:] = 1.3 * PARAMS.eps_t * rng.uniform(0.8, 1.2, loc.array.size)
    # x = g on the Dirichlet dofs, so the lifting term A (g − x) of the residual vanishes
    compat.set_dirichlet_values(x, scene.boundary.bcs)
    x.ghostUpdate()
    u.x.scatter_forward()
    solver = scene.solver
    A, b = solver.A, solver.b
    delta = x.duplicate()
    with delta.localForm() as loc:
        loc.array[:] = rng.uniform(-1, 1, loc.array.size)
    # Zero δ on Dirichlet dofs: there J is the identity and F is x − g, both linear.
    dofs = compat.dirichlet_dofs(scene.boundary.bcs)
    with delta.localForm() as loc:
        loc.array[dofs] = 0.0
    solver._jacobian(None, x, A, A)
    Jd = x.duplicate()
    A.mult(delta, Jd)

    x0 = x.copy()      # x is u's vector, which every residual evaluation overwrites

    def error(relative_step: float) -> float:
        h = relative_step * x0.norm() / delta.norm()
        xp, xm = x0.copy(), x0.copy()
        xp.axpy(h, delta)
        xm.axpy(-h, delta)
        Fp, Fm = b.duplicate(), b.duplicate()
        solver._residual(None, xp, Fp)
        solver._residual(None, xm, Fm)
        fd = Fp - Fm
        fd.scale(1 / (2 * h))
        return (fd - Jd).norm() / Jd.norm()

    errors = [error(s) for s in (1e-4, 5e-5, 2.5e-5)]
    if transition == 0.0:
        assert errors[0] < 1e-6
    # the central difference of an exact tangent is off by O(h²) alone: a quarter per halving
    np.testing.assert_allclose(np.array(errors[:-1]) / errors[1:], 4.0, rtol=0.1)


def run_curve(comm, **kw):
    scene, law = tension_scene(comm, **kw)
    curve = []
    stepper = LoadStepper(scene,
                          StepperOptions(initial_step=0.05, max_step=0.05, min_step=0.05 / 64, growth=1.0),
                          on_step=lambda rec: curve.append((rec.fraction, scene.reactions()[0])))
    report = stepper.run()
    return report, np.array(curve), law


def test_tension_curve_serial_equals_parallel(comm):
    """A small VMIB bar pulled past its peak (homogeneous softening to 1.9 ε_t, before it could snap
    back): the load–displacement curve on COMM_WORLD equals the one on COMM_SELF (serial, on every
    rank) to 1e-7 of the peak load (LU, same steps; two solves stopped at Newton's rtol 1e-9 differ by
    that times the conditioning, which softening raises). The curve rises, peaks and softens, and matches the
    material-point uniaxial-stress curve."""
    report_s, curve_s, _ = run_curve(MPI.COMM_SELF)
    assert report_s.completed
    peak = np.abs(curve_s[:, 1]).max()
    if comm.size > 1:        # serially COMM_WORLD is COMM_SELF: nothing to compare
        report_w, curve_w, _ = run_curve(comm)
        assert report_w.completed
        assert [r.fraction for r in report_w.records] == [r.fraction for r in report_s.records]
        np.testing.assert_allclose(curve_w[:, 1], curve_s[:, 1], rtol=0, atol=1e-7 * peak)
    k = int(np.argmax(curve_s[:, 1]))
    assert 0 < k < len(curve_s) - 1 and curve_s[-1, 1] < 0.8 * peak
    # homogeneous state: the bar's stress (reaction / area 1) is the material point's uniaxial stress
    point = drive(vmib_point(PARAMS, "lebedev-14"), "uniaxial-stress", 1.9 * PARAMS.eps_t, 20)
    np.testing.assert_allclose(curve_s[:, 1], point["stress"][1:], rtol=1e-6)


def test_bound_on_new_broken_cells_cuts_back_and_reports_unstable(comm):
    """max_new_broken = 0 forbids any cell to pass the bond peak in one step. In the homogeneous bar all
    cells pass it together, so the stepper cuts back to its minimum step and then accepts the step,
    flagged unstable with the reason, instead of hiding it; the run still completes."""
    domain = box_mesh(comm, (1.0, 1.0, 2.0), (3, 3, 5))
    law = vmib.VMIB(PARAMS, get_rule("lebedev-14"), max_new_broken=0)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    scene = Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, 2.0 * 1.6 * PARAMS.eps_t)])
    report = LoadStepper(scene,
                         StepperOptions(initial_step=0.1, max_step=0.1, min_step=0.1 / 8)).run()
    assert report.completed
    flagged = [r for r in report.records if r.unstable]
    assert len(flagged) == 1 and "newly past the bond peak" in flagged[0].note
    assert flagged[0].cutbacks == 3 and flagged[0].increment == pytest.approx(0.1 / 8)


@pytest.mark.parametrize("cut_integrity", [0.01, float(np.exp(-1 / vmib.VMIBParameters().n))])
def test_cut_candidates_follow_the_cut_integrity(comm, cut_integrity):
    """The EPM cuts exactly the cells whose worst bond's integrity exp(−c κⁿ) has fallen to the law's
    cut_integrity: κ_cut = (−ln f_cut / c)^(1/n), set here 1e-9 below and above it in alternate cells.
    At f_cut = exp(−1/n) κ_cut is the single bond's force peak (c n)^(−1/n) (closed form, 1e-12)."""
    params = vmib.VMIBParameters()
    law = vmib.VMIB(params, get_rule("lebedev-14"), cut_integrity=cut_integrity)
    scene = Scene(box_mesh(comm, (1.0, 1.0, 1.0), (3, 3, 3)), law, [Fixed(Face("zmin"), (0, 1, 2))], [])
    kappa_cut = (-np.log(cut_integrity) / params.c) ** (1 / params.n)
    if cut_integrity > 0.5:
        assert kappa_cut == pytest.approx(vmib.peak_stretch(params.c, params.n), rel=1e-12)
    n = law.history.n_owned
    keys = compat.original_cell_index(scene.domain)
    above = keys % 2 == 1
    kappa = law.bond_history.x.array.reshape(-1, law.rule.num_directions)
    kappa[:, 3] = np.where(above, kappa_cut * (1 + 1e-9), kappa_cut * (1 - 1e-9))
    cells, normals = law.history.cut_candidates()
    assert normals is None
    np.testing.assert_array_equal(cells, np.flatnonzero(above[:n]))
    assert comm.allreduce(len(cells)) > 0


@pytest.mark.parametrize("value", [0.0, 1.0, float("nan")])
def test_cut_integrity_outside_the_open_unit_interval_is_refused(value):
    with pytest.raises(ParameterError, match="cut_integrity"):
        vmib.VMIB(vmib.VMIBParameters(), get_rule("lebedev-14"), cut_integrity=value)


def test_separation_energy_is_the_closed_form_sphere_sum():
    """Equal triaxial tension stretches every bond alike, so the energy a point dissipates to full
    separation is the sphere sum of one bond's, 4π k ε_t² Γ(2/n)/(n c^(2/n)) (any rule: Σ w = 4π):
    the driven point's dissipated energy matches it within 1e-4 (trapezoidal work over 4000 steps; the
    tail past 6 ε_t holds exp(−c 6⁴) of it: nothing; f_min's residual stiffness stores, dissipates no
    energy)."""
    k, _ = vmib.bond_stiffness(PARAMS.E, PARAMS.nu)
    c, n = PARAMS.c, PARAMS.n
    expected = 4 * np.pi * k * PARAMS.eps_t**2 * math.gamma(2 / n) / (n * c ** (2 / n))
    closed = vmib.separation_energy(PARAMS.E, PARAMS.nu, PARAMS.eps_t, c, n)
    assert closed == pytest.approx(expected, rel=1e-12)
    out = drive(vmib_point(PARAMS, "lebedev-14"), "triaxial-tension", 6 * PARAMS.eps_t, 4000)
    assert out["dissipated_energy"][-1] == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("onset", [1.0, vmib.BAND_ONSET])
@pytest.mark.parametrize("size", [0.01, 0.04])
def test_crack_band_dissipates_the_fracture_energy_per_cell_size(size, onset):
    """With --fracture-energy G_f and --element-size h a point under triaxial tension dissipates G_f / h
    to full separation (the definition of the stretch: checked against the driven law, not the
    formula), for two sizes a factor 4 apart and the stretch starting at the bond peak or at the
    default onset, within 1e-3 (the trapezoidal work of 16000 steps over a branch stretched up to 46×);
    up to the onset κ_m (c n κ_mⁿ = m) the curve is the paper law's, to round-off."""
    paper_energy = vmib.separation_energy(PARAMS.E, PARAMS.nu, PARAMS.eps_t, PARAMS.c, PARAMS.n)
    fracture_energy = 2.0 * paper_energy * 0.04
    band = drive(vmib_point(PARAMS, "lebedev-14", fracture_energy=fracture_energy, element_size=size,
                            band_onset=onset), "triaxial-tension", 100 * PARAMS.eps_t, 16000)
    assert band["dissipated_energy"][-1] * size == pytest.approx(fracture_energy, rel=1e-3)
    paper = drive(vmib_point(PARAMS, "lebedev-14"), "triaxial-tension", 100 * PARAMS.eps_t, 16000)
    kappa_m = vmib.peak_stretch(PARAMS.c, PARAMS.n) * onset ** (1 / PARAMS.n)
    pre = np.array(band["strain"]) < kappa_m * PARAMS.eps_t
    assert pre.sum() > 100
    np.testing.assert_allclose(np.array(band["stress"])[pre], np.array(paper["stress"])[pre], rtol=1e-12)


def crack_band_energy_closed_form(rule, fracture_energy: float, size: float, direction: np.ndarray,
                                  onset: float) -> float:
    """The energy per unit volume the crack band dissipates to full separation along the proportional
    path ε = s E (E = `direction`), computed bond by bond, independently of the law's UFL. With
    A = (|ε_n|/ε_b)ⁿ, B = (|γ|²/ε_b²)ⁿ per unit s the paper's exponent is A sⁿ + B s²ⁿ, ψ = a s² with
    a = ½ (k ε_n² + r |γ|²), and the bond's work is ∫ f dψ. Its ray force 2 a s f has the log-slope
    1 − c n (A sⁿ + 2 B s²ⁿ), which reaches 1 − m at s_m, s_mⁿ = 2 q_m / (A + √(A² + 8 q_m B)) with
    q_m = m/(c n); the band keeps the paper's work up to s_m and multiplies the paper's work beyond it
    by β: both by adaptive quadrature of the paper's f (to 6 s_m: beyond, the exponent exceeds
    q_pk 6ⁿ, and f < e^(−324))."""
    k, r = vmib.bond_stiffness(PARAMS.E, PARAMS.nu)
    c, n = PARAMS.c, PARAMS.n
    q_m = onset / (c * n)
    beta = float(vmib.crack_band_stretch(fracture_energy, size, PARAMS.E, PARAMS.nu, PARAMS.eps_t, c, n,
                                         onset))
    total = 0.0
    for xi, w in zip(rule.directions, rule.weights, strict=True):
        eps_n = xi @ direction @ xi
        gamma = direction @ xi - eps_n * xi
        eps_b = PARAMS.eps_t if eps_n >= 0 else PARAMS.eps_c
        A, B = (abs(eps_n) / eps_b) ** n, (gamma @ gamma / eps_b**2) ** n
        if A + B == 0.0:
            continue                                   # a bond the path does not stretch
        s_m = (2 * q_m / (A + math.sqrt(A * A + 8 * q_m * B))) ** (1 / n)
        a = 0.5 * (k * eps_n**2 + r * gamma @ gamma)

        def work(s, A=A, B=B, a=a):
            return math.exp(-c * (A * s**n + B * s ** (2 * n))) * 2 * a * s

        pre = quad(work, 0.0, s_m, epsabs=0.0, epsrel=1e-12)[0]
        post = quad(work, s_m, 6 * s_m, epsabs=0.0, epsrel=1e-12)[0]    # f < exp(−6ⁿ/n) beyond
        total += w * (pre + beta * post)
    return total


@pytest.mark.parametrize("onset", [1.0, vmib.BAND_ONSET])
@pytest.mark.parametrize("path, max_strain", [("uniaxial-strain", 450.0), ("shear", 3000.0)])
@pytest.mark.parametrize("size", [0.01, 0.04])
def test_crack_band_stretches_the_post_peak_energy_of_every_bond(path, max_strain, size, onset):
    """Off triaxial tension the bonds also shear. The crack band maps each bond's strain back along its
    ray past the onset on the ray (its force peak, or further on), so along any proportional path every
    bond's work past the onset is β times the paper's and the point dissipates the bond-by-bond closed
    form (`crack_band_energy_closed_form`): uniaxial strain (axis bonds normal, diagonals mixed) and
    simple shear (axis bonds in pure shear, diagonals in tension and compression), two sizes a factor 4
    apart, onset at the peak and the default, within 1e-4 (the trapezoidal work of 8000 steps and
    f_min = 1e-6 of stiffness left). A stretch of κ = q^(1/n) itself, of degree 2 in the strain where
    the shear term dominates, misses it by 40–70 %."""
    rule = get_rule("lebedev-14")
    paper_energy = vmib.separation_energy(PARAMS.E, PARAMS.nu, PARAMS.eps_t, PARAMS.c, PARAMS.n)
    fracture_energy = 2.0 * paper_energy * 0.04
    direction = np.zeros((3, 3))
    if path == "shear":
        direction[0, 1] = direction[1, 0] = 0.5
    else:
        direction[0, 0] = 1.0
    band = drive(vmib_point(PARAMS, rule.name, fracture_energy=fracture_energy, element_size=size,
                            band_onset=onset), path, max_strain * PARAMS.eps_t, 8000)
    expected = crack_band_energy_closed_form(rule, fracture_energy, size, direction, onset)
    assert band["dissipated_energy"][-1] == pytest.approx(expected, rel=1e-4)


def test_crack_band_onset_keeps_the_paper_peak_under_uniaxial_stress():
    """At the paper law's peak under uniaxial stress (bazant-oh-21) the bond along the pull is past its
    own peak (ray ratio 3.1) but short of the default onset m = 4: the crack band's curve is the
    paper's up to there, so its peak stress is the paper's to round-off on any cell size (1e-12;
    docs/design.md §3). Stretched from the bonds' peaks (m = 1) that bond holds its force up and the
    peak rises with refinement: at h = 0.00625 m more than 5 % over the paper's by 2 ε_t (measured
    8.5 %; its peak, 10.7 % over, comes at 3.4 ε_t)."""
    paper = drive(vmib_point(PARAMS, "bazant-oh-21"), "uniaxial-stress", 2 * PARAMS.eps_t, 40)
    peak = max(paper["stress"])
    assert paper["stress"][-1] < peak                  # the path passes the peak
    for size in (0.05, 0.00625):
        band = drive(vmib_point(PARAMS, "bazant-oh-21", fracture_energy=100.0, element_size=size),
                     "uniaxial-stress", 2 * PARAMS.eps_t, 40)
        assert max(band["stress"]) == pytest.approx(peak, rel=1e-12)
    early = drive(vmib_point(PARAMS, "bazant-oh-21", fracture_energy=100.0, element_size=0.00625,
                             band_onset=1.0), "uniaxial-stress", 2 * PARAMS.eps_t, 40)
    assert max(early["stress"]) > 1.05 * peak


def test_crack_band_refuses_a_cell_too_coarse_for_the_fracture_energy():
    """A cell whose pre-peak energy alone exceeds G_f / h cannot dissipate G_f: refused, naming the
    option and the largest size (G_f over the pre-peak energy density)."""
    pre = vmib.separation_energy(PARAMS.E, PARAMS.nu, PARAMS.eps_t, PARAMS.c, PARAMS.n, part="pre")
    fracture_energy = 10.0
    limit = f"{fracture_energy / pre:.4g}"
    with pytest.raises(ParameterError, match=rf"element-size = 1 m: must be under {limit} m"):
        vmib_point(PARAMS, "lebedev-14", fracture_energy=fracture_energy, element_size=1.0)
