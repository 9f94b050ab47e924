"""The fast VMIB assembly (σ and its tangents per cell, rockfrac_fx.materials.cell_stress) against the
form path (the sphere sum expanded in the forms), its independent oracle: the assembled residual, the
Jacobian and the loading tangent of path following at nontrivial states; a restore; and solved scenes,
under load control and under dissipation control. Every test runs serially and on every rank."""

from dataclasses import replace

import numpy as np
import pytest
from mpi4py import MPI
from petsc4py import PETSc

from cases import weak_layer_bar as bar
from meshes.box import box_mesh
from rockfrac_fx.cli import stepper_options
from rockfrac_fx.epm.contact import ContactParameters
from rockfrac_fx.epm.flaws import rectangle
from rockfrac_fx.epm.method import ElementPartition
from rockfrac_fx.loading import Displacement, Face, Fixed
from rockfrac_fx.materials import vmib
from rockfrac_fx.scene import Scene
from rockfrac_fx.sphere import get_rule
from rockfrac_fx.state import rollback, snapshot
from rockfrac_fx.stepping import LoadStepper, StepperOptions

PARAMS = vmib.VMIBParameters()
EPS_T = PARAMS.eps_t
# Both paths evaluate the same UFL law in differently ordered sums (Mandel contractions per cell
# against the tensor contraction inside the element kernel): each entry is a sum of some 10² terms
# of one size, so they agree to ~1e-15 of the largest entry; 1e-12 leaves room and still fails for
# any missing or wrong term (a bond's f' or a bulk factor changes entries by O(1)).
ROUND_OFF = 1e-12
LENGTHS = (0.1, 0.05, 0.2)


def strained(x: np.ndarray, scale: float, wobble: float = 0.0) -> np.ndarray:
    """A displacement whose strain varies from cell to cell: ε_zz from 0.5 to 2 × `scale` ε_t along x
    (bonds past their peak where it is large), shears and a lateral contraction; `wobble` modulates it
    by ±wobble, so that from a state without, every bond's stretch changes: some load further, some
    unload (none keeps its history exactly, a tie whose tangent round-off decides)."""
    e = scale * EPS_T * (1 + wobble * np.cos(60 * x[1] + 20 * x[0] + 10 * x[2]))
    return np.vstack([0.3 * e * x[2] * np.sin(40 * x[1]) - 0.2 * e * x[0],
                      0.4 * e * x[0] * x[2] / LENGTHS[0],
                      e * (0.5 + 15.0 * x[0]) * x[2]])


def scene_pair(comm, variant: str) -> tuple[Scene, Scene]:
    """The same scene built with the form and the expression assembly, on one mesh: a VMIB block on
    rollers pulled along z; `variant` adds the history ("history"), a crack band ("crack band") or an
    element partition with a notch whose cut cells scale the bulk ("partition")."""
    domain = box_mesh(comm, LENGTHS, (4, 3, 5))
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    driven = [Displacement(Face("zmax"), 2, 2.0 * EPS_T * LENGTHS[2])]
    scenes = []
    for assembly in ("form", "expression"):
        options = {"fracture_energy": 150.0} if variant == "crack band" else {}
        law = vmib.VMIB(PARAMS, get_rule("lebedev-14"), assembly=assembly, **options)
        epm = None
        if variant == "partition":
            notch = rectangle((0.03, 0.025, 0.1 + 1e-4), (0, 0, 1), (1, 0, 0), 0.03, 0.06, name="notch")
            epm = ElementPartition(domain, ContactParameters(), flaws=[notch], grow=False)
        scenes.append(Scene(domain, law, fixed, driven, epm=epm, name=f"fast_{assembly}"))
    return scenes[0], scenes[1]


def set_state(scene: Scene, wobble: float, fraction: float = 0.4) -> None:
    """History from the strain `strained(1.2)`, then u = strained(1.2, wobble) and the load `fraction`,
    whose prescribed displacement differs from u (the residual's lifting is not zero)."""
    scene.u.interpolate(lambda x: strained(x, 1.2))
    scene.material.hooks.commit()
    scene.u.interpolate(lambda x: strained(x, 1.2, wobble))
    scene.set_load(fraction)


def assembled(scene: Scene, loading: bool = False) -> tuple[np.ndarray, PETSc.Mat]:
    """(the Newton residual's owned entries, a copy of the tangent, or the path's loading tangent)."""
    newton = scene.newton
    b = newton.b.duplicate()
    newton.assemble_residual(b)
    if loading:
        scene.path.solver._assemble_tangent(secant=False)
    else:
        newton.assemble_tangent()
    return b.array.copy(), newton.A.copy()


def relative_difference(comm, a: tuple, b: tuple) -> tuple[float, float]:
    """max |Δ| over max |a| of the residuals and of the matrices (global)."""
    r = comm.allreduce(float(np.abs(a[0] - b[0]).max(initial=0.0)), op=max)
    r_scale = comm.allreduce(float(np.abs(a[0]).max(initial=0.0)), op=max)
    D = a[1].copy()
    D.axpy(-1.0, b[1])
    return r / r_scale, D.norm(PETSc.NormType.INFINITY) / a[1].norm(PETSc.NormType.INFINITY)


@pytest.mark.parametrize("variant", ["history", "crack band", "partition"])
def test_residual_and_tangents_equal_the_form_path(comm, variant):
    """At a state past the bond peak in some cells, with a history κ_max some bonds unload from and
    others pass, and a load whose Dirichlet values differ from u: the residual (with its lifting), the
    Jacobian and the loading tangent of dissipation control agree with the form path to ROUND_OFF;
    and at the committed state itself, where every bond ties with its history, the loading tangents
    agree too (and differ from the Jacobian: the ties are decided, in both paths alike)."""
    form, fast = scene_pair(comm, variant)
    for scene in (form, fast):
        set_state(scene, wobble=0.1)
    history = fast.material.state
    past = history.peaked if variant == "crack band" else history.history >= history.peak
    assert comm.allreduce(int(past.sum()), op=MPI.SUM) > 0
    if variant == "partition":
        assert fast.epm.cells.count() > 0
    for loading in (False, True):
        residual, tangent = relative_difference(comm, assembled(form, loading), assembled(fast, loading))
        assert residual < ROUND_OFF and tangent < ROUND_OFF, (loading, residual, tangent)
    for scene in (form, fast):
        set_state(scene, wobble=0.0)
    reference = assembled(form, loading=True)
    assert relative_difference(comm, reference, assembled(fast, loading=True))[1] < ROUND_OFF
    assert relative_difference(comm, reference, assembled(fast))[1] > 1e-3


def test_a_restore_re_evaluates_the_fields(comm):
    """The fields are no state: after assembling at another state, restoring the scene and the history
    of a snapshot gives the residual and tangent of that snapshot's state (the form path's there)."""
    form, fast = scene_pair(comm, "history")
    for scene in (form, fast):
        set_state(scene, wobble=0.1)
    saved = snapshot(fast.stateful)
    reference = assembled(form)
    fast.u.interpolate(lambda x: strained(x, 1.7))
    fast.material.hooks.commit()
    fast.set_load(0.9)
    assembled(fast)
    rollback(fast.stateful, saved)
    residual, jacobian = relative_difference(comm, reference, assembled(fast))
    assert residual < ROUND_OFF and jacobian < ROUND_OFF, (residual, jacobian)


def tension_curve(comm, assembly: str) -> tuple[list, np.ndarray]:
    """A 1×1×2 VMIB bar on rollers pulled along z to 1.9 ε_t (past its peak), 20 load steps:
    (the steps' Newton iterations, the reactions)."""
    domain = box_mesh(comm, (1.0, 1.0, 2.0), (3, 3, 5))
    law = vmib.VMIB(PARAMS, get_rule("lebedev-14"), assembly=assembly)
    fixed = [Fixed(Face("zmin"), (2,)), Fixed(Face("xmin"), (0,)), Fixed(Face("ymin"), (1,))]
    scene = Scene(domain, law, fixed, [Displacement(Face("zmax"), 2, 2.0 * 1.9 * EPS_T)])
    forces = []
    report = LoadStepper(scene, StepperOptions(initial_step=0.05, max_step=0.05, min_step=0.05 / 64,
                                               growth=1.0),
                         on_step=lambda record: forces.append(scene.reactions()[0])).run()
    assert report.completed
    return [r.newton_iterations for r in report.records], np.array(forces)


def test_load_controlled_bar_equals_the_form_path(comm):
    """The bar through its peak and softening: the same reactions to 1e-7 of the peak (two solves
    stopped at Newton's rtol 1e-9 differ by that times the conditioning, which softening raises; an
    iteration count may differ by one where a residual ends near the tolerance)."""
    iterations_form, form = tension_curve(comm, "form")
    iterations_fast, fast = tension_curve(comm, "expression")
    peak = np.abs(form).max()
    assert np.argmax(form) < len(form) - 1 and form[-1] < 0.8 * peak      # it softened
    assert len(fast) == len(form)
    assert max(abs(a - b) for a, b in zip(iterations_fast, iterations_form, strict=True)) <= 1
    np.testing.assert_allclose(fast, form, rtol=0, atol=1e-7 * peak)


def bar_path(comm, assembly: str, steps: int) -> list[tuple]:
    """The weak-layer bar (cases/weak_layer_bar) under dissipation control with its loading tangent,
    `steps` steps (Δτ not adapted to the iterations): per step (control, λ, R, dissipation)."""
    args = bar.parser().parse_args(["--layers", "6", "--rule", "lebedev-14", "--steps", "30",
                                    "--vmib-assembly", assembly, "--out", "unused"])
    scene = bar.build(args, comm)
    rows = []
    options = replace(stepper_options(args, path=True), adapt=False)
    LoadStepper(scene, options, on_step=lambda r: rows.append(
        (r.control, r.fraction, scene.reactions()[0], r.dissipation_total))).run(max_steps=steps)
    return rows


def test_dissipation_controlled_bar_equals_the_form_path(comm):
    """The snap-back of the weak-layer bar traced by dissipation control (the bordered solver assembles
    the loading tangent from its own field): the same controls per step, and λ, R and the dissipated
    energy to 1e-6 of their largest values (Newton's and the constraint's tolerances)."""
    form = bar_path(comm, "form", 30)
    fast = bar_path(comm, "expression", 30)
    assert [r[0] for r in fast] == [r[0] for r in form] and "dissipation" in {r[0] for r in form}
    for k in (1, 2, 3):
        scale = max(abs(r[k]) for r in form)
        np.testing.assert_allclose([r[k] for r in fast], [r[k] for r in form], rtol=0, atol=1e-6 * scale)
