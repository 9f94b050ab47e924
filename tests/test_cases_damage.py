"""The damage example cases (paper §5–6): the heterogeneous cylinder and the prism with a 45° circular
crack, on coarse meshes and few steps.

Every asserted number comes from an independent computation on the same mesh:
* the cylinder's initial stiffness against the discrete Voigt/Reuss bounds of its own Weibull field;
* where and when damage starts, from one linear (contact: positively homogeneous) solve at the full load
  and the closed-form onset criteria (tension cut-off / strain, Mohr–Coulomb);
* the prism's first damage near the flaw's rim and its first wings steeper than the flaw;
* the outputs (summary.json, history.csv, cracks/*.vtp, figures) against each other.
Serially and under `mpirun -n 2` (the fields are keyed by original cell index).
"""

import csv
import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import ufl
from dolfinx import fem

from cases import heterogeneous_cylinder as cylinder
from cases import prism_circular_crack as prism
from rockfrac_fx import compat
from rockfrac_fx.cli import stepper_options
from rockfrac_fx.materials.damage import TENSION
from rockfrac_fx.materials.elastic import lame
from rockfrac_fx.stepping import LoadStepper
from rockfrac_fx.validate import MODULUS_RANGE, STRESS_RANGE, ParameterError, interval

REPO = Path(__file__).resolve().parents[1]
CYLINDER_MESH = ["--mesh-size", "0.2"]                        # 1,099 tets
PRISM_MESH = ["--mesh-size", "0.02", "--refine-size", "0.006"]  # 2,976 tets, 162 cut by the flaw


def history(out: Path) -> list[dict]:
    with open(out / "history.csv") as f:
        return [{k: v if k in ("note", "unstable", "control") else float(v) for k, v in row.items()}
                for row in csv.DictReader(f)]


def owned_values(f: fem.Function) -> np.ndarray:
    """DG0 values of the owned cells, in cell order."""
    n = compat.owned_cells(f.function_space.mesh)
    return f.x.array[compat.cell_dofs(f.function_space)[0][:n, 0]]


def cell_strains(scene) -> np.ndarray:
    """(n_owned, 3, 3) strain of the current displacement (P1: one per cell)."""
    space = compat.dg0_space(scene.domain, (3, 3))
    eps = fem.Function(space)
    eps.interpolate(compat.expression(scene.eps, space))
    n = compat.owned_cells(scene.domain)
    return eps.x.array.reshape(-1, 9)[compat.cell_dofs(space)[0][:n, 0]].reshape(-1, 3, 3)


def parameter(law, name: str, n: int) -> np.ndarray:
    c = law.const[name]
    return owned_values(c) if isinstance(c, fem.Function) else np.full(n, float(c.value))


def onset_fractions(scene, law) -> np.ndarray:
    """Load fraction at which each owned cell would start to damage, from ONE solve at the full load with
    D = 0: the response is linear (the cylinder) or positively homogeneous of degree 1 (the prism's
    penalty contact: ⟨−g⟩₊, the closed-crack indicator and the Coulomb cap all scale with u), so the
    strain at fraction f is f·ε(1). The onset criteria are then homogeneous of degree 1 in ε and
    σ̃ = C:ε (compression positive for Mohr–Coulomb, p1 major, p3 minor):
      tension (strain): ε_max ≥ σ_t/E;  tension (stress): σ̃_max ≥ σ_t;
      shear: p1 − p3 (1+sinφ)/(1−sinφ) ≥ σ_c.
    The fraction is strength / (criterion at f = 1), +inf where a criterion is not positive."""
    scene.set_load(1.0)
    result = scene.solver.solve()
    assert result.converged, result.reason_name
    eps = np.linalg.eigvalsh(cell_strains(scene))                 # ascending
    n = len(eps)
    E, nu = parameter(law, "E", n), parameter(law, "nu", n)
    st, sc, phi = (parameter(law, k, n) for k in ("sigma_t", "sigma_c", "phi"))
    lmbda, mu = lame(E, nu)
    sig = lmbda[:, None] * eps.sum(axis=1, keepdims=True) + 2 * mu[:, None] * eps
    tension = eps[:, 2] * E if law.params.tension_onset == "strain" else sig[:, 2]
    s = np.sin(np.radians(phi))
    shear = -sig[:, 0] + sig[:, 2] * (1 + s) / (1 - s)
    with np.errstate(divide="ignore"):
        f = np.minimum(np.where(tension > 0, st / tension, np.inf), np.where(shear > 0, sc / shear, np.inf))
    scene.u.x.array[:] = 0.0
    scene.set_load(0.0)
    return f


def global_min(comm, values: np.ndarray) -> float:
    from mpi4py import MPI
    return comm.allreduce(float(values.min()) if values.size else math.inf, op=MPI.MIN)


def step_damage(scene, law, args, steps: int, stop=None) -> list[np.ndarray]:
    """Run up to `steps` full steps (no cut-back: asserted, so step k is at load fraction k/steps), until
    `stop()` (collective) holds after a step; D of the owned cells after each step."""
    n = compat.owned_cells(scene.domain)
    out, increments = [], []

    def record(r):
        out.append(law.history.damage()[:n].copy())
        increments.append(r.increment)

    stepper = LoadStepper(scene, stepper_options(args), on_step=record)
    for _ in range(steps):
        stepper.run(max_steps=1)
        if stop is not None and stop():
            break
    np.testing.assert_allclose(increments, 1 / steps, rtol=1e-12)
    return out


# ----------------------------------------------------------------------------------------- cylinder

@pytest.mark.parametrize("shape", [5.0, 1e4])
def test_cylinder_initial_stiffness_within_discrete_voigt_reuss_bounds(comm, shared_tmp, shape):
    """The case's first-step stiffness k = F/d (no cell damaged yet: asserted) against bounds computed
    from its own E field. With uniform ν the homogeneous solution u₀ (E ≡ Ē) on the same mesh and
    supports gives, by the minimum of the potential energy (u₀ is admissible) and of the complementary
    energy over the discretely equilibrated DG0 stresses (σ₀ scaled), exactly for the discrete problem:

        k₀ / Σ wᵢ Ē/Eᵢ  ≤  k  ≤  k₀ Σ wᵢ Eᵢ/Ē,     wᵢ = share of cell i in the strain energy of u₀

    (the Reuss and Voigt bounds; with roller platens wᵢ = Vᵢ/V up to the facetted side). Tolerance 1e-7
    relative: Newton rtol 1e-9. For the paper's a = 5 the bounds are ~5 % apart; for a = 1e4 the field is
    uniform to ~1e-4 and they pinch k to ~1e-8 of k₀: the case uses the field it samples, cell by cell.
    Also k₀ ≤ Ē V/H² (the uniaxial field u_z = −d z/H, u_r = ν d r/H is admissible: Voigt for u₀)."""
    out = Path(shared_tmp) / "cylinder"
    argv = CYLINDER_MESH + ["--steps", "1", "--increment", "1e-3", "--weibull-E", str(shape),
                            "--out", str(out)]
    assert cylinder.main(argv) == 0
    row = history(out)[0]
    assert row["damaged_cells"] == 0 and row["cut_cells"] == 0
    k = row["force"] / row["displacement"]

    scene = cylinder.build(cylinder.parser().parse_args(argv), comm)
    law, total = scene.law, scene.total_load
    E_field = law.const["E"]
    E_i = owned_values(E_field).copy()
    E_bar = 73.5e9
    E_field.x.array[:] = E_bar
    scene.set_load(1.0)
    assert scene.solver.solve().converged
    k0 = scene.reactions()[0] / total
    q = ufl.TestFunction(compat.dg0_space(scene.domain))
    sigma = scene.material.stress
    energy = fem.assemble_vector(compat.form(0.5 * ufl.inner(sigma, scene.eps) * q * scene.dx))
    n = compat.owned_cells(scene.domain)
    e = energy.array[compat.cell_dofs(q.ufl_function_space())[0][:n, 0]]
    sums = comm.allreduce(np.array([e.sum(), (e * E_i / E_bar).sum(), (e * E_bar / E_i).sum()]))
    voigt, reuss = k0 * sums[1] / sums[0], k0 * sums[0] / sums[2]
    assert reuss * (1 - 1e-7) <= k <= voigt * (1 + 1e-7), (reuss, k, voigt)
    volume = compat.assemble_scalar(compat.form(1.0 * scene.dx), comm)
    assert k0 <= E_bar * volume / cylinder.H**2 * (1 + 1e-7)      # Voigt, homogeneous: uniaxial field


def test_cylinder_damage_starts_when_and_where_the_linear_solution_says(comm):
    """One linear solve at the full load with D = 0 gives every cell's onset fraction fᵢ (Mohr–Coulomb
    with the stress tension cut-off, each cell its own Weibull E, σ_c, σ_t). The increment is then set so
    the weakest cell fails at 3.5 steps: steps 1–3 (f ≤ 3/3.5 of the onset) must leave every cell at
    D = 0, and step 4 must damage at least every cell with fᵢ ≤ 4/3.5 of the onset (its first solve uses
    D = 0, i.e. the linear state; the re-solves only add damage). The margins (±14 %) dwarf solver
    round-off; the set holds ≥ 1 cell by construction."""
    args = cylinder.parser().parse_args(CYLINDER_MESH + ["--steps", "1", "--increment", "1.0"])
    scene = cylinder.build(args, comm)
    law, total = scene.law, scene.total_load
    f = onset_fractions(scene, law)
    onset_mm = global_min(comm, f) * abs(total) * 1e3
    args.steps, args.increment = 4, onset_mm / 3.5
    scene.boundary.driven[0] = replace(scene.boundary.driven[0], total=-args.steps * args.increment * 1e-3)
    D = step_damage(scene, law, args, 4)
    fraction_onset = f * abs(total) * 1e3 / (args.increment * 3.5)   # in units of the weakest onset
    for k in range(3):
        assert comm.allreduce(int(np.count_nonzero(D[k])), op=_sum()) == 0
    expected = fraction_onset <= 4 / 3.5
    assert comm.allreduce(int(expected.sum()), op=_sum()) >= 1
    assert np.all(D[3][expected] > 0)


def _sum():
    from mpi4py import MPI
    return MPI.SUM


# -------------------------------------------------------------------------------------------- prism

def rim_distance(points: np.ndarray, flaw) -> np.ndarray:
    """Distance from points to the flaw's rim circle: √(d_n² + (d_p − a)²)."""
    d = points - flaw.center
    dn = d @ flaw.normal
    dp = np.linalg.norm(d - np.outer(dn, flaw.normal), axis=1)
    return np.hypot(dn, dp - flaw.half_lengths[0])


def test_prism_first_damage_at_the_rim_and_wings_steeper_than_the_flaw(comm):
    """The onset fractions of one homogeneous contact solve (see onset_fractions) set the increment so the
    first uncut cell fails at 2.5 steps. Then: no rock damage in steps 1–2 (the flaw's own cut cells
    are excluded: their strain carries the slip); at step 3 every cell with fᵢ ≤ 3/2.5 of the onset is
    damaged, and every damaged uncut cell lies within 2 of its own longest edges of the rim circle — the
    stress of a crack is singular only at its front, and a P1 mesh resolves that concentration in the
    cells touching the front (the centroid of a cell touching the rim is within ~1 edge of it; 2 edges
    allow a second layer). Premise (asserted): the first cell fails at a mean stress ≥ 2.5× below the
    far field's onset σ_t/ν (tension by strain under uniaxial compression), so by a concentration, and
    the crack front is the only one in the scene.
    Wings: the run stops at the first step that cuts cells beyond the flaw; by step 6 (2.4× the onset
    load) the first cell's strain is ≥ 2.4× its onset strain (damage only softens, so a damaged cell
    strains more), D ≥ 1 − λ/2.4 = 0.958 ≥ D_c, so that step exists. Its tensile cells are cut normal
    to the most tensile principal stress, which next to a sliding rim turns the new plane towards the
    load axis (maximum tangential stress: kink 70.5° from the flaw, 25.5° from z, |n_z| = 0.43): every
    |n_z| < sin 45° = |n_z| of the flaw. (Later, as the crack runs through the coarse prism, cells cut
    in the lateral, mode III parts of the front tilt more: the assertion holds for the first wings.)"""
    args = prism.parser().parse_args(PRISM_MESH + ["--steps", "1", "--increment", "0.1"])
    scene = prism.build(args, comm)
    law, total = scene.law, scene.total_load
    n = compat.owned_cells(scene.domain)
    flaw_cells = scene.epm.cells.mask[:n].copy()
    f = np.where(flaw_cells, np.inf, onset_fractions(scene, law))
    f_min = global_min(comm, f)
    # far from the flaw the state is uniaxial compression σ: tension by strain fails at σ = σ_t/ν (20 MPa)
    remote = abs(total) / prism.LZ * 73.5e9                        # mean axial stress at f = 1 (elastic)
    assert f_min * remote <= (5e6 / 0.25) / 2.5
    steps, increment = 6, f_min * abs(total) * 1e3 / 2.5           # mm: the first onset at 2.5 steps
    args.steps, args.increment = steps, increment
    scene.boundary.driven[0] = replace(scene.boundary.driven[0], total=-steps * increment * 1e-3)
    initial_cut = scene.epm.cells.count()
    D = step_damage(scene, law, args, steps, stop=lambda: scene.epm.cells.count() > initial_cut)
    assert len(D) >= 3
    for k in range(2):
        assert comm.allreduce(int(np.count_nonzero(D[k][~flaw_cells])), op=_sum()) == 0
    expected = f / f_min <= 3 / 2.5
    assert np.all(D[2][expected] > 0)
    vertices = compat.cell_vertex_coordinates(scene.domain)[:n]
    edges = np.max([np.linalg.norm(vertices[:, i] - vertices[:, j], axis=1)
                    for i in range(4) for j in range(i + 1, 4)], axis=0)
    damaged = (D[2] > 0) & ~flaw_cells
    assert comm.allreduce(int(damaged.sum()), op=_sum()) >= 1
    dist = rim_distance(vertices.mean(axis=1), prism.flaw(args))
    assert np.all(dist[damaged] <= 2 * edges[damaged]), (dist[damaged], edges[damaged])
    part = scene.epm.cells.partition                               # owned cut cells, first growth
    grown = ~flaw_cells[part.cells]
    assert comm.allreduce(int(grown.sum()), op=_sum()) >= 1
    tensile = grown & (law.history.mode[part.cells] == TENSION)
    nz = np.concatenate(comm.allgather(np.abs(part.normal[tensile, 2])))
    assert np.all(nz < math.sqrt(0.5)), np.sort(nz)[-5:]


def test_prism_outputs_agree(comm, shared_tmp):
    """A short run through the onset on the coarse mesh (5 displacement-controlled steps of 7.1e-3 mm:
    the first rock cells fail at ~0.022 mm on this mesh, step 4, and grow the crack at step 5):
    summary.json, history.csv, the crack files and the figures exist, and agree: the summary's cut cells
    and crack area equal the last history row; the last crack file holds that many polygons, whose areas
    (recomputed from their vertices) sum to the crack area (1e-9 relative); the crack area starts at
    the flaw's own cut cells, whose sections approximate the disc (π a², within the staircase of the
    disc edge: its scale is h/a = 30 % at 6 mm cells on a 20 mm radius; 35 % is that with a margin); the
    summary's milestones are the history's."""
    out = Path(shared_tmp) / "prism"
    argv = ["--steps", "5", "--increment", "0.0071", "--control", "displacement", "--out", str(out)]
    assert prism.main(PRISM_MESH + argv) == 0
    if comm.rank != 0:
        return
    rows = history(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["completed"] and summary["steps"] == len(rows) == 5
    assert summary["cut_cells"] == rows[-1]["cut_cells"]
    assert summary["crack_area"] == pytest.approx(rows[-1]["crack_area"], rel=1e-12)
    for name in ("load_curve.png", "damage.png", "cracks.png", "section_y.png", "cracks.pvd"):
        assert (out / name).stat().st_size > 0, name
    import pyvista as pv
    last = sorted((out / "cracks").glob("crack_*.vtp"))[-1]
    crack = pv.read(str(last))
    assert crack.n_cells == summary["cut_cells"]
    area = sum(_polygon_area(crack.points[crack.get_cell(i).point_ids]) for i in range(crack.n_cells))
    assert area == pytest.approx(summary["crack_area"], rel=1e-9)
    first = pv.read(str(sorted((out / "cracks").glob("crack_*.vtp"))[0]))
    a0 = sum(_polygon_area(first.points[first.get_cell(i).point_ids]) for i in range(first.n_cells))
    assert first.n_cells == summary["initial_cut_cells"]
    assert a0 == pytest.approx(math.pi * 0.02**2, rel=0.35)
    damaged = [r["step"] for r in rows if r["damaged_cells"] > 0]
    grown = [r["step"] for r in rows if r["cut_cells"] > summary["initial_cut_cells"]]
    assert damaged and grown, "the prism run must damage and grow within its steps (else nothing is checked)"
    assert summary["first_damage"]["step"] == damaged[0]
    assert summary["first_growth"]["step"] == grown[0]
    peak = max(rows, key=lambda r: abs(r["force"]))
    assert summary["peak"]["step"] == peak["step"]
    assert summary["peak_force"] == pytest.approx(max(abs(r["force"]) for r in rows), rel=1e-12)


def _polygon_area(p: np.ndarray) -> float:
    """Area of a planar polygon (fan triangulation from its first vertex)."""
    return 0.5 * float(sum(np.linalg.norm(np.cross(p[i] - p[0], p[i + 1] - p[0]))
                           for i in range(1, len(p) - 1)))


def test_cylinder_passes_its_event_knobs_to_the_law(comm, tmp_path):
    """--event-group and --damage-change-tol reach the damage law the scene runs (the defaults when
    unset)."""
    out = ["--out", str(tmp_path / "unused")]
    law = cylinder.build(cylinder.parser().parse_args(CYLINDER_MESH + out), comm).law
    assert (law.event_group, law.change_tol) == (law.EVENT_GROUP, law.CHANGE_TOL)
    argv = CYLINDER_MESH + ["--event-group", "0.2", "--damage-change-tol", "0.5"] + out
    law = cylinder.build(cylinder.parser().parse_args(argv), comm).law
    assert (law.event_group, law.change_tol) == (0.2, 0.5)


# ---------------------------------------------------------------------------------------- bad input

@pytest.mark.parametrize(("module", "argv", "names"), [
    (cylinder, ["--weibull-strength", "0"], ["weibull-strength = 0.0", "[1, 10000]"]),
    (cylinder, ["--weibull-E", "nan"], ["weibull-E = nan"]),
    (cylinder, ["--mesh-size", "0.001"], ["mesh-size = 0.001", "[0.02, 0.5]"]),
    (cylinder, ["--event-group", "2"], ["event-group = 2", "[0, 1]"]),
    (cylinder, ["--damage-change-tol", "0"], ["damage-change-tol = 0", "(0, 1]"]),
    (cylinder, ["--increment", "-1e-3"], ["increment = -0.001", "(0, 1]"]),
    (cylinder, ["--platens", "glued"], ["platens = 'glued'", "rollers, clamped"]),
    (cylinder, ["--seed-E", "-1"], ["seed-E = -1"]),
    # physically absurd moduli and strengths: refused by validate's physical ranges, not ending in NaN
    (cylinder, ["--E", "1e300"], ["E = 1e+300", interval(*MODULUS_RANGE)]),
    (cylinder, ["--E", "1e-300"], ["E = 1e-300", interval(*MODULUS_RANGE)]),
    (cylinder, ["--sigma-c", "1e-300"], ["sigma-c = 1e-300", interval(*STRESS_RANGE)]),
    # a shape below 1 is neither a Weibull shape in range nor `none` (homogeneous)
    (cylinder, ["--weibull-E", "0.5"], ["weibull-E = 0.5", "[1, 10000]", "or none"]),
    (cylinder, ["--steps", "10", "--checkpoint-every", "11"], ["checkpoint-every = 11", "[0, 10]"]),
    (prism, ["--radius", "0.05"], ["radius = 0.05", "(0, 0.045]"]),
    (prism, ["--friction", "-0.1"], ["friction = -0.1", "[0, 10]"]),
    (prism, ["--residual-bulk", "0"], ["residual-bulk = 0.0", "[1e-08, 0.1]"]),
    (prism, ["--steps", "0"], ["steps = 0"]),
])
def test_bad_options_name_the_parameter_and_range(module, argv, names):
    """Bad values raise ParameterError while parsing (before any mesh), naming option and range."""
    with pytest.raises(ParameterError) as err:
        module.main(argv)
    for name in names:
        assert name in str(err.value)


@pytest.mark.serial
@pytest.mark.parametrize("script", ["heterogeneous_cylinder", "prism_circular_crack"])
def test_command_line_bad_input_is_one_line_exit_2(script):
    """The real command line: exit code 2 and a single line on stderr naming the option."""
    proc = subprocess.run([sys.executable, f"cases/{script}.py", "--weibull-strength", "0.5"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "weibull-strength = 0.5" in lines[0], proc.stderr


def test_parser_defaults_are_the_papers():
    """Defaults hold the paper's values (Table 2 / Table 3 and the text), and the documented choices."""
    c = cylinder.parser().parse_args([])
    assert (c.increment, c.E, c.nu, c.sigma_c) == (3.55e-3, 73.5e9, 0.25, 50e6)
    assert (c.weibull_E, c.weibull_strength) == (5.0, 4.0)
    assert c.mesh_size == 0.0506 and c.steps * c.increment > 0.621   # passes the paper's initiation
    p = prism.parser().parse_args([])
    assert (p.steps, p.increment, p.radius, p.dip) == (800, 3.55e-5, 0.02, 45.0)
    assert (p.mesh_size, p.refine_size) == (0.0049, 0.002)
