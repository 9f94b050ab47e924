"""Isotropic scalar damage with Mohr–Coulomb shear and tensile failure (paper eqs. 6–11, docs/design.md §5).

Stress (eq. 8): σ = (1 − D) C:ε, with C isotropic from per-cell E, ν and D a DG0 field (one value per
cell: P1 strains are constant per tetrahedron). D is irreversible and 0 ≤ D ≤ D_max < 1: the residual
stiffness (1 − D_max) C keeps the tangent positive definite, so a fully damaged region still solves.

Sign conventions. ε and σ are tension-positive tensors, as everywhere in rockfrac_fx. Principal strains
ε_a ≤ ε_b ≤ ε_c (ascending) and the effective (undamaged) principal stresses σ̃_i = λ_L tr ε + 2μ ε_i,
in the same order and along the same axes. For Mohr–Coulomb only, stresses are compression-positive:
p1 = −σ̃_a (major compressive), p3 = −σ̃_c (minor compressive; negative in tension), and

    F = p1 − p3 (1 + sin φ)/(1 − sin φ)                                    shear failure when F ≥ σ_c

so uniaxial compression fails at p1 = σ_c and a confinement p3 raises it to σ_c + p3 (1+sinφ)/(1−sinφ).
Failure criteria are evaluated on the strain state (equivalently on σ̃ = C:ε, eq. 7's effective
stress), so D is a pure function of the strain and the committed D.

Tension (eq. 11): ε_t = ε_c (largest principal strain, tension positive). The cell fails in tension
when ε_t ≥ σ_t/E (`tension_onset="strain"`, the paper's ε_3 = σ_t/E) or, with `tension_onset="stress"`,
when σ̃_c ≥ σ_t (the classical tension cut-off of Mohr–Coulomb). Both agree in uniaxial tension; under
uniaxial compression the Poisson strain ν|ε| is tensile, so "strain" fails cells in tension at an axial
stress σ_t/ν, before Mohr–Coulomb unless σ_t ≥ ν σ_c, and "stress" never does. Then

    D_t = 1 − λ σ_t / (E ε_t)

Shear (eq. 10): ε1 = −ε_a (major compressive principal strain magnitude), D_s = 1 − λ σ_c / (E ε1);
a state meeting F ≥ σ_c without compressive strain (ε1 ≤ 0) gets no shear damage. Tension has priority
(the tension cut-off): a cell meeting both criteria takes the tensile law. The trial D is clipped to
[0, D_max] and D_new = max(D_committed, D_trial).

With these definitions the residual stress after failure is λ times the strength in uniaxial stress:
σ = (1 − D) E ε = λ σ_t in tension and λ σ_c in compression (any φ), for strains up to where D reaches
D_max; beyond that the response is elastic with (1 − D_max) E. Under displacement control D jumps to
1 − λ at the onset, a brittle drop from σ_t (σ_c) to λσ_t (λσ_c). Damage is isotropic: a cell damaged
in tension is as soft in compression (crack closure is the element partition method's contact).

Crack normals for cutting cells with D ≥ D_c (eigenvectors with a deterministic sign, largest component
positive): tension → the principal direction of σ̃_c (most tensile); shear → the Mohr–Coulomb plane
normal n = sin α e1 + cos α e3, α = 45° − φ/2, with e1 the major compressive and e3 the most tensile
principal direction: the plane contains e2 and makes the angle α with e1 (the load axis in uniaxial
compression; 30° for φ = 30°), its normal makes α with e3.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from dolfinx import fem
from mpi4py import MPI

from rockfrac_fx import compat
from rockfrac_fx.materials import elastic
from rockfrac_fx.materials.base import Material
from rockfrac_fx.state import State
from rockfrac_fx.stepping import within_limit
from rockfrac_fx.validate import ParameterError, check_choice, check_finite_range, check_int_range

Field = float | fem.Function   # a number (a fem.Constant in the forms) or a DG0 field (heterogeneous)

NONE, TENSION, SHEAR = 0, 1, 2   # failure modes
TENSION_ONSETS = ("strain", "stress")
FIELD_NAMES = ("E", "nu", "sigma_t", "sigma_c", "phi", "lam")


@dataclass(frozen=True)
class DamageParameters:
    """Material constants. Defaults: paper Table 2 (E, ν, σ_c); σ_t, φ, λ, D_c are our choices."""

    E: Field = 73.5e9           # Young's modulus [Pa]
    nu: Field = 0.25            # Poisson's ratio [-]
    sigma_t: Field = 5.0e6      # tensile strength [Pa] (not in the paper: σ_c/10)
    sigma_c: Field = 50.0e6     # uniaxial compressive strength [Pa] (the paper's "critical stress")
    phi: Field = 30.0           # friction angle [degrees] (not in the paper)
    lam: Field = 0.1            # residual strength ratio λ [-] (not in the paper; the usual 0.1)
    D_max: float = 0.99         # cap on D: residual stiffness 1 % keeps the operator non-singular
    D_c: float = 0.95           # critical damage for cutting (EPM), twice the onset strain at λ = 0.1;
    #                             D_c > D_max: no cell is ever cut
    tension_onset: str = "strain"   # "strain": ε_t ≥ σ_t/E (paper); "stress": σ̃_max ≥ σ_t (cut-off)

    def check(self) -> None:
        """Raise ParameterError naming the first parameter outside its range (collective for fields)."""
        _check_field("E", self.E, low=0.0, low_open=True)
        _check_field("nu", self.nu, low=0.0, high=0.5, high_open=True)
        _check_field("sigma_t", self.sigma_t, low=0.0, low_open=True)
        _check_field("sigma_c", self.sigma_c, low=0.0, low_open=True)
        _check_field("phi", self.phi, low=0.0, high=90.0, high_open=True, hint=" (degrees)")
        _check_field("lam", self.lam, low=0.0, high=1.0, low_open=True, hint=" (residual strength ratio λ)")
        check_finite_range("D_max", self.D_max, low=0.0, high=1.0, high_open=True)
        check_finite_range("D_c", self.D_c, low=0.0, high=1.0, low_open=True,
                           hint=" (above D_max: no cell is cut)")
        check_choice("tension_onset", self.tension_onset, TENSION_ONSETS)


def _check_field(name: str, value, hint: str = "", **bounds) -> None:
    """check_finite_range on a number, or on the global minimum and maximum of a DG0 field."""
    if not isinstance(value, fem.Function):
        check_finite_range(name, value, hint=hint, **bounds)
        return
    dofs, bs = compat.cell_dofs(value.function_space)
    if dofs.shape[1] != 1 or bs != 1:
        raise ParameterError(f"{name}: a field must be scalar DG0 (one value per cell)")
    comm = value.function_space.mesh.comm
    a = value.x.array
    if not comm.allreduce(bool(np.isfinite(a).all()), op=MPI.LAND):
        raise ParameterError(f"{name}: the field has non-finite values")
    lo = comm.allreduce(float(a.min()) if a.size else math.inf, op=MPI.MIN)
    hi = comm.allreduce(float(a.max()) if a.size else -math.inf, op=MPI.MAX)
    check_finite_range(f"{name} (field minimum)", lo, hint=hint, **bounds)
    check_finite_range(f"{name} (field maximum)", hi, hint=hint, **bounds)


def stress(eps, D, E, nu):
    """σ = (1 − D) C:ε (UFL; D, E, ν numbers, Constants or DG0 fields)."""
    return (1 - D) * elastic.stress(eps, E, nu)


def effective_principal_stresses(strain_eigs: np.ndarray, E, nu) -> np.ndarray:
    """Principal values of C:ε (tension positive) in the order of `strain_eigs` ((n, 3) ascending)."""
    lmbda, mu = elastic.lame(np.asarray(E, dtype=float), np.asarray(nu, dtype=float))
    return lmbda[..., None] * strain_eigs.sum(axis=-1, keepdims=True) + 2 * mu[..., None] * strain_eigs


def mohr_coulomb(p1: np.ndarray, p3: np.ndarray, phi) -> np.ndarray:
    """F = p1 − p3 (1+sinφ)/(1−sinφ), compression positive, φ in degrees."""
    s = np.sin(np.radians(phi))
    return p1 - p3 * (1 + s) / (1 - s)


def failure_mode(strain_eigs: np.ndarray, E, nu, sigma_t, sigma_c, phi, tension_onset: str = "strain"):
    """Per-cell mode NONE / TENSION / SHEAR of the (n, 3) ascending principal strains (tension first)."""
    s = effective_principal_stresses(strain_eigs, E, nu)
    if tension_onset == "strain":
        tension = strain_eigs[:, 2] >= np.asarray(sigma_t) / np.asarray(E)
    else:
        tension = s[:, 2] >= sigma_t
    shear = mohr_coulomb(-s[:, 0], -s[:, 2], phi) >= sigma_c
    return np.where(tension, TENSION, np.where(shear, SHEAR, NONE)).astype(np.int8)


def _formula(lam, strength, E, strain, n: int) -> np.ndarray:
    """1 − λ·strength/(E·strain), and −inf where strain ≤ 0 (no damage from that law)."""
    num, den = (np.broadcast_to(np.asarray(x, dtype=float), (n,)) for x in (lam * strength, E * strain))
    ratio = np.divide(num, den, out=np.full(n, np.inf), where=den > 0)
    return 1.0 - ratio


def damage_update(strain_eigs: np.ndarray, D_old: np.ndarray, E, nu, sigma_t, sigma_c, phi, lam,
                  D_max: float, tension_onset: str = "strain") -> np.ndarray:
    """New D per cell from its (n, 3) ascending principal strains: max(D_old, trial) with trial in [0, D_max].

    Material arguments are numbers or (n,) arrays (heterogeneous cells); φ in degrees.
    """
    n = len(strain_eigs)
    mode = failure_mode(strain_eigs, E, nu, sigma_t, sigma_c, phi, tension_onset)
    d_t = _formula(lam, sigma_t, E, strain_eigs[:, 2], n)
    d_s = _formula(lam, sigma_c, E, -strain_eigs[:, 0], n)
    trial = np.where(mode == TENSION, d_t, np.where(mode == SHEAR, d_s, 0.0))
    return np.maximum(D_old, np.clip(trial, 0.0, D_max))


def onset_scale(strain_eigs: np.ndarray, E, nu, sigma_t, sigma_c, phi, lam,
                tension_onset: str = "strain") -> np.ndarray:
    """Per cell, the smallest factor s > 0 (an infimum) such that the strain scaled by s damages an
    undamaged cell: damage_update(s ε, 0) > 0 for every s above it; inf where no s does.

    Every measure of the criteria is positively homogeneous of degree 1 in ε, so each branch is a
    ratio (docs/design.md §5):

        tension:  m_t = σ̃_c / σ_t (stress onset) or E ε_c / σ_t (strain onset), needs ε_c > 0,
                  s_t = max(1/m_t, λ σ_t / (E ε_c))      (the second: D_t > 0)
        shear:    m_s = F / σ_c, needs ε1 = −ε_a > 0,
                  s_s = max(1/m_s, λ σ_c / (E ε1)),  valid only below the tension onset 1/m_t
                  (tension has priority: above it the tensile formula applies)

    and s = min(s_t, s_s). Material arguments as damage_update.
    """
    n = len(strain_eigs)
    E, sigma_t, sigma_c, lam = (np.broadcast_to(np.asarray(x, dtype=float), (n,))
                                for x in (E, sigma_t, sigma_c, lam))
    s = effective_principal_stresses(strain_eigs, E, nu)
    e_c, e_1 = strain_eigs[:, 2], -strain_eigs[:, 0]
    m_t = s[:, 2] / sigma_t if tension_onset == "stress" else E * e_c / sigma_t
    m_s = mohr_coulomb(-s[:, 0], -s[:, 2], phi) / sigma_c

    def ratio(num, den):
        return np.divide(num, den, out=np.full(n, np.inf), where=den > 0)

    onset_t = ratio(np.ones(n), m_t)
    s_t = np.where((m_t > 0) & (e_c > 0), np.maximum(onset_t, ratio(lam * sigma_t, E * e_c)), np.inf)
    s_s = np.where((m_s > 0) & (e_1 > 0), np.maximum(ratio(np.ones(n), m_s), ratio(lam * sigma_c, E * e_1)),
                   np.inf)
    return np.minimum(s_t, np.where(s_s < onset_t, s_s, np.inf))


def _at(params: dict, cells: np.ndarray) -> dict:
    """damage_update's material arguments restricted to `cells` (per-cell arrays sliced, numbers kept)."""
    return {k: v[cells] if isinstance(v, np.ndarray) else v for k, v in params.items()}


def _canonical(vectors: np.ndarray) -> np.ndarray:
    """Flip each (n, 3) vector so its largest-magnitude component is positive (a deterministic sign)."""
    k = np.argmax(np.abs(vectors), axis=1)
    sign = np.sign(vectors[np.arange(len(vectors)), k])
    return vectors * np.where(sign == 0, 1.0, sign)[:, None]


def crack_normals(eigvecs: np.ndarray, mode: np.ndarray, phi) -> np.ndarray:
    """(n, 3) unit crack normals from principal directions (eigh columns, ascending strain) and the mode.

    SHEAR: the Mohr–Coulomb plane normal sin α e1 + cos α e3, α = 45° − φ/2; otherwise the most tensile
    principal direction e3.
    """
    e1, e3 = _canonical(eigvecs[:, :, 0]), _canonical(eigvecs[:, :, 2])
    alpha = np.radians(45.0 - 0.5 * np.broadcast_to(np.asarray(phi, dtype=float), (len(mode),)))
    shear = np.sin(alpha)[:, None] * e1 + np.cos(alpha)[:, None] * e3
    return _canonical(np.where((mode == SHEAR)[:, None], shear, e3))


class CriticalCells(NamedTuple):
    """Owned cells with D ≥ D_c (local indices), their crack normals (n, 3) and failure modes."""

    cells: np.ndarray
    normals: np.ndarray
    modes: np.ndarray


class Damage:
    """The damage law bound to a scene: parameters (Constants or DG0 fields), D, and the step hooks.

    max_new_damaged: how many cells may start to damage (D from 0 to > 0) in one step before the stepper
    is asked to cut back (None: no bound). change_tol: an update of D larger than this in a cell counts
    as a change that makes the stepper re-solve the same load. event_group: under event control
    (rockfrac_fx.stepping), the cells whose onsets lie within this relative load of the next one start
    with it, as one event.
    """

    name = "damage"
    CHANGE_TOL = 1e-6
    EVENT_GROUP = 1e-2

    def __init__(self, params: DamageParameters | None = None, max_new_damaged: int | None = None,
                 change_tol: float = CHANGE_TOL, event_group: float = EVENT_GROUP):
        self.params = params or DamageParameters()
        self.params.check()
        if max_new_damaged is not None:
            check_int_range("max_new_damaged", max_new_damaged, low=0)
        check_finite_range("change_tol", change_tol, low=0.0, high=1.0, low_open=True)
        check_finite_range("event_group", event_group, low=0.0, high=1.0)
        self.max_new_damaged = max_new_damaged
        self.change_tol = change_tol
        self.event_group = event_group

    def build(self, domain, eps, cut_mask: Callable[[], np.ndarray] | None = None) -> Material:
        """The damage material of `domain` (rockfrac_fx.materials.base); with `cut_mask`, D changes in
        cut cells do not count as post-step changes (their bulk is a residual: they change nothing)."""
        p = self.params
        self.const = {k: v if isinstance(v, fem.Function) else fem.Constant(domain, float(v))
                      for k, v in ((k, getattr(p, k)) for k in FIELD_NAMES)}
        self.D = fem.Function(compat.dg0_space(domain), name="damage")
        self.history = DamageHistory(self, domain, eps, cut_mask)
        E, nu = self.const["E"], self.const["nu"]
        return Material(stress(eps, self.D, E, nu), hooks=self.history, state=self.history,
                        events=self.history, output=self.D, damage=lambda: self.D.x.array,
                        cut_candidates=self.history.cut_candidates, parameters=self.summary(domain))

    def summary(self, domain) -> dict:
        """The parameters as numbers for summary.json; a heterogeneous one (a Weibull field) as its mean
        over the mesh's cells, summed exactly in original cell order: the same on any number of ranks
        (a restart compares these numbers). Collective."""
        values: dict = {"tension_onset": self.params.tension_onset, "D_max": self.params.D_max}
        comm, n = domain.comm, compat.owned_cells(domain)
        keys = compat.original_cell_index(domain)[:n]
        for name, c in self.const.items():
            if isinstance(c, fem.Function):       # local: a field or a number, as DamageParameters allows
                parts = comm.allgather((keys, c.x.array[:n]))                       # DG0: dof = cell
                order = np.argsort(np.concatenate([q[0] for q in parts]))
                cells = np.concatenate([q[1] for q in parts])[order]
                values[f"{name}_mean"] = math.fsum(cells) / len(cells)
            else:
                values[name] = float(c.value)
        return values

    def cells_at_critical(self) -> CriticalCells:
        """Owned cells with D ≥ D_c and their crack normals from the current strain (collective)."""
        return self.history.cells_at_critical()


class DamageHistory:
    """Step hooks of the damage law: bound newly damaged cells, update D, re-solve while D changes.

    commit() evaluates D from the converged strain (the solve used the committed D: a secant, staggered
    scheme) and post_step() reports how many cells changed by more than change_tol, so the stepper
    re-solves at the same load until D is consistent with the strain. The loop ends: D only grows, is
    capped at D_max, and each counted change exceeds change_tol (besides the stepper's own bound).
    """

    key = "law"

    def __init__(self, law: Damage, domain, eps, cut_mask: Callable[[], np.ndarray] | None = None):
        self.law = law
        self.comm = domain.comm
        self.n_owned = compat.owned_cells(domain)
        tensors = compat.dg0_space(domain, (3, 3))
        self.strain = fem.Function(tensors)
        self.expr = compat.expression(eps, tensors)
        self._strain_dofs = compat.cell_dofs(tensors)[0][:, 0]
        self._d_dofs = compat.cell_dofs(law.D.function_space)[0][:, 0]
        self.mode = np.zeros(len(self._d_dofs), dtype=np.int8)   # mode of the last increase of D
        self._changes = 0
        self._hold = self._armed = False     # event control (scale, hold): transient, set every step
        # bool per local cell, cut or not (an element partition's). A cut cell's bulk stress is scaled
        # to a residual, so its D no longer matters and its changes do not count as post-step changes
        # (they would force re-solves that change nothing).
        self.cut_mask = cut_mask

    def _cell_strains(self) -> np.ndarray:
        self.strain.interpolate(self.expr)
        return self.strain.x.array.reshape(-1, 9)[self._strain_dofs].reshape(-1, 3, 3)

    def damage(self) -> np.ndarray:
        """Committed D of every local cell (owned then ghost), in cell order."""
        return self.law.D.x.array[self._d_dofs]

    def parameters(self) -> dict:
        """Material arguments of damage_update: numbers (Constants) or per-cell arrays (fields)."""
        values = {}
        for name, c in self.law.const.items():
            if isinstance(c, fem.Function):
                values[name] = c.x.array[compat.cell_dofs(c.function_space)[0][:, 0]]
            else:
                values[name] = float(c.value)
        p = self.law.params
        return values | {"D_max": p.D_max, "tension_onset": p.tension_onset}

    def _trial(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(principal strains, committed D, trial D) of every local cell from the current displacement."""
        eigs = np.linalg.eigvalsh(self._cell_strains())
        D_old = self.damage()
        return eigs, D_old, damage_update(eigs, D_old, **self.parameters())

    def newly_damaged(self) -> int:
        """Owned cells (global count) whose D would leave 0 in the current trial state."""
        _, D_old, D_new = self._trial()
        n = self.n_owned
        return int(self.comm.allreduce(int(np.count_nonzero((D_old[:n] == 0) & (D_new[:n] > 0)))))

    def accept(self) -> tuple[bool, str]:
        return within_limit(self.newly_damaged, self.law.max_new_damaged, "newly damaged", "max_new_damaged")

    # Events (rockfrac_fx.stepping): the onsets, one event at a time ----------------------------------
    def _onset_scales(self, eigs: np.ndarray, D_old: np.ndarray) -> np.ndarray:
        """onset_scale of every local cell; inf where the cell is damaged already or cut."""
        p = self.parameters()
        scales = onset_scale(eigs, **{k: p[k] for k in ("E", "nu", "sigma_t", "sigma_c", "phi", "lam",
                                                       "tension_onset")})
        scales[D_old > 0] = np.inf
        if self.cut_mask is not None:
            scales[self.cut_mask()] = np.inf
        return scales

    def _smallest(self, scales: np.ndarray) -> float:
        """The global minimum of `scales` over the owned cells (collective)."""
        local = scales[: self.n_owned]
        return float(self.comm.allreduce(float(local.min()) if local.size else np.inf, op=MPI.MIN))

    def scale(self) -> float:
        """The smallest factor by which the current strain field, scaled, starts the damage of an
        undamaged, uncut owned cell (inf: none can start). Collective."""
        return self._smallest(self._onset_scales(np.linalg.eigvalsh(self._cell_strains()), self.damage()))

    def arm(self) -> None:
        """The current state is an event (its scale is 1): the next commit starts the onsets within
        `event_group` of it."""
        self._armed = True

    def hold(self, on: bool) -> None:
        """While on, a commit starts the damage of no cell but those of an armed event; cells damaged
        already follow their strain as always."""
        self._hold, self._armed = on, False

    def _held(self, eigs: np.ndarray, D_old: np.ndarray, D_new: np.ndarray) -> np.ndarray:
        """D_new under hold: no onset but an armed event's, whose cells (scale within event_group of the
        smallest, taken at least 1) start at their onset (the strain scaled up to it, so that round-off
        in the event's load cannot leave them undamaged)."""
        fresh = D_old == 0
        D_new = np.where(fresh, D_old, D_new)
        if not self._armed:
            return D_new
        self._armed = False
        scales = self._onset_scales(eigs, D_old)
        smallest = self._smallest(scales)
        if not np.isfinite(smallest):
            return D_new
        event = scales <= max(smallest, 1.0) * (1.0 + self.law.event_group)
        factor = np.maximum(scales[event], 1.0) * (1.0 + 1e-9)
        D_new[event] = damage_update(eigs[event] * factor[:, None], D_old[event],
                                     **_at(self.parameters(), event))
        return D_new

    def commit(self) -> None:
        eigs, D_old, D_new = self._trial()
        if self._hold:
            D_new = self._held(eigs, D_old, D_new)
        raised = D_new > D_old
        p = self.parameters()
        mode = failure_mode(eigs, p["E"], p["nu"], p["sigma_t"], p["sigma_c"], p["phi"], p["tension_onset"])
        self.mode[raised] = mode[raised]
        changed = (D_new - D_old)[: self.n_owned] > self.law.change_tol
        if self.cut_mask is not None:
            changed &= ~self.cut_mask()[: self.n_owned]
        changed = np.count_nonzero(changed)
        self._changes = int(self.comm.allreduce(int(changed)))
        self.law.D.x.array[self._d_dofs] = D_new
        self.law.D.x.scatter_forward()   # ghosts take the owner's value

    def post_step(self) -> int:
        """Cells changed by more than change_tol in the last commit (then 0 until the next commit)."""
        changes, self._changes = self._changes, 0
        return changes

    def state(self) -> State:
        """D and the failure mode of every local cell (Stateful)."""
        return State(cells={"D": self.damage(), "mode": self.mode})

    def restore_state(self, state: State) -> None:
        self.law.D.x.array[self._d_dofs] = state.cells["D"]
        self.law.D.x.scatter_forward()
        self.mode[:] = state.cells["mode"]
        self._changes = 0

    def cells_at_critical(self) -> CriticalCells:
        n = self.n_owned
        cells = np.flatnonzero(self.damage()[:n] >= self.law.params.D_c).astype(np.int32)
        _, vectors = np.linalg.eigh(self._cell_strains()[cells])
        phi = self.parameters()["phi"]
        phi = phi[cells] if isinstance(phi, np.ndarray) else phi
        modes = self.mode[cells]
        return CriticalCells(cells, crack_normals(vectors, modes, phi), modes)

    def force(self) -> int:
        """Nothing to break explicitly: D follows the converged strain (staggered update)."""
        return 0

    def cut_candidates(self) -> tuple[np.ndarray, np.ndarray]:
        """Owned cells with D ≥ D_c and their crack normals (tensile or Mohr–Coulomb plane), for the
        element partition method's post-step routine."""
        critical = self.cells_at_critical()
        return critical.cells, critical.normals
