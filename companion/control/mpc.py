"""The finite-horizon MPC of one linear subsystem: tube-based robust (TRMPC) or plain.

Nominal problem (Mammarella et al. 2022, Eq. 19-20; Mayne, Seron & Raković, "Robust model
predictive control of constrained linear systems with bounded disturbances", Automatica 41,
2005):

    min_v  Σ_{i<N} z_iᵀ Q z_i + v_iᵀ R v_i + z_Nᵀ P z_N
    s.t.   z_{i+1} = A z_i + B v_i,  z_i ∈ Z (1 ≤ i ≤ N−1),  v_i ∈ V (i < N),  z_N ∈ Z_N

applied as u = v_0* + K (x − z_0) (paper Eq. 12; the extraction writes "u_k = v*_{0|k} + K x",
the evident intent being the error feedback of Eq. 12-13). P solves the DARE of (A, B, Q, R);
Z_N is the maximal admissible set of the nominal system under the DARE's LQR gain inside
(Z, V) (`invariant.maximal_admissible_set`).

Which z_0: the paper writes z_{0|k} = x_k (Eq. 20), with which K (x − z) would vanish. Here
each step first tries z_0 = x (a reset of the tube: the error restarts at 0), and if that QP
is infeasible it keeps the tube's own nominal state z_0 = z_{1|k−1}, for which the shifted
previous plan is feasible by construction (recursive feasibility, Mayne et al. 2005);
if the solver still fails, that shifted plan is applied (`PlanSource.SHIFTED_PLAN`). Either
way x − z_0 stays in the tube S whose support tightened Z and V, so x ∈ X and u ∈ U.

The plain MPC (baseline): the same model, weights, horizon and terminal construction on the
untightened X and U, z_0 = x always, no error feedback; when its QP fails it applies the
shifted previous plan open loop.

QP forms: condensed (the inputs only: dense, small; DAQP's form) or sparse (inputs and states,
the dynamics as equalities; OSQP's natural form). Both are built once; per step only f and the
row bounds change, linearly in z_0.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.linalg

from companion.control import cache as disk
from companion.control.errors import ControlSettingsError
from companion.control.invariant import TerminalSet, maximal_admissible_set
from companion.control.linearize import LinearModel
from companion.control.qp import QpSolver, QpStatus


class PlanSource(enum.Enum):
    QP_FROM_STATE = "qp_from_state"  # z_0 = x: the tube reset
    QP_FROM_NOMINAL = "qp_from_nominal"  # z_0 = the tube's nominal state
    SHIFTED_PLAN = "shifted_plan"  # no QP solution: the previous plan, shifted


@dataclass(frozen=True)
class SubsystemDesign:
    """Everything the MPC of one subsystem needs, fixed at design time. Bounds are symmetric
    half-widths in deviation coordinates: X = {|x| ≤ state_bounds}, U = {|u| ≤ input_bounds};
    Z and V are the tightened ones (equal to X and U for the plain MPC)."""

    model: LinearModel
    q: np.ndarray
    r: np.ndarray
    p: np.ndarray  # terminal cost, DARE
    k_terminal: np.ndarray  # LQR gain of the DARE: v = K_t z in the terminal set
    k_tube: np.ndarray  # the robust K of u = v + K (x − z); zeros for the plain MPC
    state_bounds: np.ndarray
    input_bounds: np.ndarray
    z_bounds: np.ndarray
    v_bounds: np.ndarray
    terminal: TerminalSet
    horizon: int
    tube: bool


def dare(a: np.ndarray, b: np.ndarray, q: np.ndarray,
         r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P, K) of the infinite-horizon LQR: P of the discrete algebraic Riccati equation and
    K = −(R + BᵀPB)⁻¹ BᵀPA (u = K x)."""
    p = scipy.linalg.solve_discrete_are(a, b, q, r)
    k = -np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
    return p, k


def terminal_ingredients(a: np.ndarray, b: np.ndarray, q: np.ndarray, r: np.ndarray,
                         z_bounds: np.ndarray, v_bounds: np.ndarray,
                         cache_dir: Path | None = None
                         ) -> tuple[np.ndarray, np.ndarray, TerminalSet]:
    """(P, K_t, Z_N): the DARE and the maximal admissible set of z⁺ = (A + B K_t) z in
    (Z, V), cached on disk by their inputs (the set's LPs take a fraction of a second)."""
    cache = cache_dir if cache_dir is not None else disk.default_cache_dir()
    path = cache / f"terminal-{disk.digest('terminal-2', a, b, q, r, z_bounds, v_bounds)}.npz"
    entry = disk.load(path)
    if entry is not None and {"p", "k", "rows", "bounds", "j_star"} <= entry.keys():
        return entry["p"], entry["k"], TerminalSet(entry["rows"], entry["bounds"],
                                                   int(entry["j_star"]))
    p, k_t = dare(a, b, q, r)
    n = a.shape[0]
    t = maximal_admissible_set(a + b @ k_t, np.vstack([np.eye(n), k_t]),
                               np.concatenate([z_bounds, v_bounds]))
    disk.save(path, {"p": p, "k": k_t, "rows": t.h_rows, "bounds": t.h_bounds,
                     "j_star": np.array(t.determinedness)})
    return p, k_t, t


def subsystem_design(model: LinearModel, q: np.ndarray, r: np.ndarray,
                     state_bounds: np.ndarray, input_bounds: np.ndarray, horizon: int,
                     k_tube: np.ndarray | None, z_bounds: np.ndarray | None = None,
                     v_bounds: np.ndarray | None = None,
                     cache_dir: Path | None = None) -> SubsystemDesign:
    """The design of one subsystem: terminal ingredients from the DARE; the tube's tightened
    bounds (None: the plain MPC, untightened, no error feedback)."""
    if horizon < 2:
        raise ControlSettingsError("MPC horizon must be >= 2")
    n, m = model.b.shape
    zb = state_bounds if z_bounds is None else z_bounds
    vb = input_bounds if v_bounds is None else v_bounds
    p, k_t, terminal = terminal_ingredients(model.a, model.b, q, r, zb, vb, cache_dir)
    return SubsystemDesign(model, q, r, p, k_t,
                           np.zeros((m, n)) if k_tube is None else k_tube,
                           state_bounds, input_bounds, zb, vb, terminal, horizon,
                           k_tube is not None)


@dataclass(frozen=True)
class QpData:
    """½ yᵀHy + (F z0)ᵀy, var_lower ≤ y ≤ var_upper, lower0 − M z0 ≤ A y ≤ upper0 − M z0;
    the inputs v_0..v_{N−1} are y[:N·m] (row-major, one stage after another)."""

    h: np.ndarray
    f_of_z0: np.ndarray
    a: np.ndarray
    lower0: np.ndarray
    upper0: np.ndarray
    m_of_z0: np.ndarray
    var_lower: np.ndarray
    var_upper: np.ndarray
    form: str


def _prediction(a: np.ndarray, b: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Φ (N·n × n) and Γ (N·n × N·m): [z_1..z_N] = Φ z0 + Γ [v_0..v_{N−1}]."""
    n, m = b.shape
    phi = np.zeros((horizon * n, n))
    gam = np.zeros((horizon * n, horizon * m))
    apow = np.eye(n)
    for i in range(horizon):
        apow = a @ apow
        phi[i * n:(i + 1) * n] = apow
    for i in range(horizon):  # block (i, j) = A^{i−j} B for j ≤ i
        blk = b
        for j in range(i, horizon):
            gam[j * n:(j + 1) * n, i * m:(i + 1) * m] = blk
            blk = a @ blk
    return phi, gam


def prediction_matrices(a: np.ndarray, b: np.ndarray,
                       horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Φ (N·n × n) and Γ (N·n × N·m) of x_{i+1} = A x_i + B u_i: [x_1..x_N] = Φ x_0 +
    Γ [u_0..u_{N−1}] (also the quadrotor's MPC, `companion.control.copter_mpc`)."""
    return _prediction(a, b, horizon)


def condensed_qp(d: SubsystemDesign) -> QpData:
    """The inputs only: z eliminated through the prediction matrices."""
    a, b, big_n = d.model.a, d.model.b, d.horizon
    n = b.shape[0]
    phi, gam = _prediction(a, b, big_n)
    # Γᵀ Q̄ Γ and Γᵀ Q̄ Φ with Q̄ = diag(Q, …, Q, P), stage by stage
    weights = np.stack([d.q] * (big_n - 1) + [d.p])  # N × n × n
    g3, p3 = gam.reshape(big_n, n, -1), phi.reshape(big_n, n, n)
    wg = weights @ g3
    h = 2.0 * (np.einsum("inj,ink->jk", g3, wg) + np.kron(np.eye(big_n), d.r))
    h = (h + h.T) / 2
    f_of_z0 = 2.0 * np.einsum("inj,ink->jk", wg, p3)
    t_rows = d.terminal.h_rows
    rows = np.vstack([gam[:(big_n - 1) * n], t_rows @ gam[(big_n - 1) * n:]])
    m_of_z0 = np.vstack([phi[:(big_n - 1) * n], t_rows @ phi[(big_n - 1) * n:]])
    bound = np.concatenate([np.tile(d.z_bounds, big_n - 1), d.terminal.h_bounds])
    vb = np.tile(d.v_bounds, big_n)
    return QpData(h, f_of_z0, rows, -bound, bound, m_of_z0, -vb, vb, "condensed")


def sparse_qp(d: SubsystemDesign) -> QpData:
    """Inputs and states, y = [v_0..v_{N−1}, z_1..z_N], the dynamics as equality rows."""
    a, b, big_n = d.model.a, d.model.b, d.horizon
    n, m = b.shape
    nv, nz = big_n * m, big_n * n
    h = 2.0 * scipy.linalg.block_diag(*([d.r] * big_n + [d.q] * (big_n - 1) + [d.p]))
    dyn = np.zeros((nz, nv + nz))
    for i in range(big_n):  # z_{i+1} − A z_i − B v_i = (A z0 if i == 0 else 0)
        dyn[i * n:(i + 1) * n, i * m:(i + 1) * m] = -b
        dyn[i * n:(i + 1) * n, nv + i * n:nv + (i + 1) * n] = np.eye(n)
        if i > 0:
            dyn[i * n:(i + 1) * n, nv + (i - 1) * n:nv + i * n] = -a
    term = np.zeros((d.terminal.h_rows.shape[0], nv + nz))
    term[:, nv + (big_n - 1) * n:] = d.terminal.h_rows
    rows = np.vstack([dyn, term])
    m_of_z0 = np.zeros((rows.shape[0], n))
    m_of_z0[:n] = -a  # the row bound is lower0 − M z0 = A z0 on the first block
    lower0 = np.concatenate([np.zeros(nz), -d.terminal.h_bounds])
    upper0 = np.concatenate([np.zeros(nz), d.terminal.h_bounds])
    big = np.full(n, np.inf)
    var_lower = np.concatenate([np.tile(-d.v_bounds, big_n), np.tile(-d.z_bounds, big_n - 1),
                                -big])
    var_upper = np.concatenate([np.tile(d.v_bounds, big_n), np.tile(d.z_bounds, big_n - 1),
                                big])
    return QpData(h, np.zeros((nv + nz, n)), rows, lower0, upper0, m_of_z0, var_lower,
                  var_upper, "sparse")


@dataclass(frozen=True, slots=True)
class SubsystemStatus:
    """One step of one subsystem's MPC."""

    qp: QpStatus  # of the last QP solved this step
    plan: PlanSource
    qp_solves: int  # 0, 1 or 2 this step
    iterations: int
    solve_time_s: float  # as the solver reports it, summed over this step's solves
    fallbacks: int  # SHIFTED_PLAN steps so far
    clipped: bool  # u was outside U and was clipped (the tube was left)


@dataclass
class _Plan:
    z0: np.ndarray
    v: np.ndarray  # N × m
    z_terminal: np.ndarray = field(default_factory=lambda: np.zeros(0))


class LinearMpc:
    """The per-step MPC of one subsystem (deviation coordinates in, deviation input out)."""

    def __init__(self, design: SubsystemDesign, solver: QpSolver,
                 form: str = "condensed", nominal_reset: bool = True) -> None:
        if form not in ("condensed", "sparse"):
            raise ControlSettingsError(f"QP form {form!r}: 'condensed' or 'sparse'")
        self.design = design
        self.solver = solver
        self.qp = condensed_qp(design) if form == "condensed" else sparse_qp(design)
        self.nominal_reset = nominal_reset or not design.tube
        qp = self.qp
        solver.setup(qp.h, qp.a, qp.var_lower, qp.var_upper, qp.lower0, qp.upper0)
        n, m = design.model.b.shape
        self._n, self._m, self._nv = n, m, design.horizon * m
        phi, gam = _prediction(design.model.a, design.model.b, design.horizon)
        self._phi_n, self._gam_n = phi[-n:], gam[-n:]
        self._plan: _Plan | None = None
        self.fallbacks = 0

    @property
    def plan(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The current plan (z_0, v_0..v_{N−1} as N × m), None before the first step."""
        return None if self._plan is None else (self._plan.z0.copy(), self._plan.v.copy())

    def feasible_extent(self, index: int, upto: float) -> float:
        """The largest t ≤ upto with the QP feasible from z0 = t·e_index (and from −t·e_index),
        by bisection to 1/256 of upto: how far the MPC can start off along one state alone."""
        def ok(t: float) -> bool:
            e = np.zeros(self._n)
            e[index] = t
            return all(self._solve(sign * e)[1] is not None for sign in (1.0, -1.0))

        if ok(upto):
            return upto
        lo, hi = 0.0, upto
        for _ in range(8):
            mid = (lo + hi) / 2
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        self.solver.forget()
        return lo

    def reset(self) -> None:
        """Forget the plan and the nominal state (e.g. when the loop (re)starts)."""
        self._plan = None
        self.solver.forget()

    def _solve(self, z0: np.ndarray) -> tuple[QpStatus, np.ndarray | None, int, float]:
        qp = self.qp
        mz = qp.m_of_z0 @ z0
        res = self.solver.solve(qp.f_of_z0 @ z0, qp.lower0 - mz, qp.upper0 - mz)
        v = None if res.y is None else res.y[:self._nv].reshape(-1, self._m)
        return res.status, v, res.iterations, res.solve_time_s

    def step(self, x: np.ndarray,
             anchor_shift: np.ndarray | None = None) -> tuple[np.ndarray, SubsystemStatus]:
        """u (deviation) for the state x (deviation from the reference). anchor_shift: how the
        reference moved beyond its own prediction since the last step (old − new, in this
        subsystem's coordinates), to re-express the nominal state."""
        d = self.design
        plan = self._plan
        z_pred = None
        if plan is not None:
            a, b = d.model.a, d.model.b
            z_pred = a @ plan.z0 + b @ plan.v[0]
            if anchor_shift is not None:
                z_pred = z_pred + anchor_shift
        solves, iters, t_solve = 0, 0, 0.0
        status = QpStatus.FAILED
        source = PlanSource.SHIFTED_PLAN
        v: np.ndarray | None = None
        z0 = x
        if self.nominal_reset or z_pred is None:
            status, v, it, ts = self._solve(x)
            solves, iters, t_solve = 1, it, ts
            if v is not None:
                source = PlanSource.QP_FROM_STATE
        if v is None and d.tube and z_pred is not None:
            z0 = z_pred
            status, v, it, ts = self._solve(z_pred)
            solves, iters, t_solve = solves + 1, iters + it, t_solve + ts
            if v is not None:
                source = PlanSource.QP_FROM_NOMINAL
        if v is None:
            if plan is None or z_pred is None:
                # nothing to fall back on (first step infeasible): the tube feedback alone
                self.fallbacks += 1
                u = d.k_tube @ x
                clipped = bool(np.any(np.abs(u) > d.input_bounds))
                u = np.clip(u, -d.input_bounds, d.input_bounds)
                return u, SubsystemStatus(status, source, solves, iters, t_solve,
                                          self.fallbacks, clipped)
            self.fallbacks += 1
            z_n = self._phi_n @ plan.z0 + self._gam_n @ plan.v.ravel()
            v = np.vstack([plan.v[1:], (d.k_terminal @ z_n)[None, :]])
            z0 = z_pred
        self._plan = _Plan(z0, v)
        u = v[0] + d.k_tube @ (x - z0)
        # u ∈ U by the tube's construction; the clip guards the plant when the tube was left
        # (a plant beyond the model's uncertainty, a disturbance beyond W) and is reported
        clipped = bool(np.any(np.abs(u) > d.input_bounds))
        if clipped:
            u = np.clip(u, -d.input_bounds, d.input_bounds)
        return u, SubsystemStatus(status, source, solves, iters, t_solve, self.fallbacks,
                                  clipped)
