"""One small interface for the MPC's quadratic programme, two solvers behind it.

    minimise ½ yᵀ H y + fᵀ y   s.t.   var_lower ≤ y ≤ var_upper,   lower ≤ A y ≤ upper

H, A and the variable bounds are fixed at `setup` (built once); each step changes f and the
row bounds only, and the solver starts from its previous solution (warm start) unless told
not to. A solve that does not reach an optimum returns its status and no point; the caller
decides (the MPC falls back on its shifted plan).

* `OsqpSolver`: OSQP (Stellato et al., "OSQP: an operator splitting solver for quadratic
  programs", Math. Prog. Comp. 12, 2020), first order, sparse; the design's default.
* `DaqpSolver`: DAQP (Arnström, Bemporad & Axehill, "A dual active-set solver for embedded
  quadratic programming using recursive LDLᵀ updates", IEEE TAC 67(8), 2022), dense, exact up to
  rounding, warm-started from the previous working set.

Which is used is measured (`benchmarks/bench_trmpc.py`, `docs/control.md`).
"""

from __future__ import annotations

import enum
import warnings
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.sparse as sp

from companion.control.errors import ControlSettingsError


class QpStatus(enum.Enum):
    SOLVED = "solved"
    INFEASIBLE = "infeasible"
    ITERATION_LIMIT = "iteration_limit"
    FAILED = "failed"


@dataclass(frozen=True, slots=True)
class QpResult:
    status: QpStatus
    y: np.ndarray | None  # the minimiser, None unless SOLVED
    iterations: int
    solve_time_s: float  # as the solver reports it


class QpSolver(Protocol):
    """What the MPC needs of a QP solver."""

    name: str

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None: ...

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult: ...

    def forget(self) -> None:
        """Drop the warm start (the next solve starts cold)."""
        ...


#: DAQP's "no bound": an infinite bound on a constraint of the warm-start's working set makes
#: DAQP 0.x return NaN as "solved" (measured), so infinities are passed as this
_DAQP_INF = 1e30


class DaqpSolver:
    """DAQP's reusable workspace (`daqp.Model`): the variable bounds as its simple bounds."""

    name = "daqp"

    def __init__(self, warm_start: bool = True, iter_limit: int = 1000) -> None:
        self.warm_start = warm_start
        self._iter_limit = iter_limit
        self._model: object | None = None
        self._nvar = 0
        self._bup = np.zeros(0)
        self._blo = np.zeros(0)
        self._cold_sense = np.zeros(0, dtype=np.int32)

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        import daqp

        self._nvar = h.shape[0]
        self._bup = np.ascontiguousarray(np.minimum(np.concatenate([var_upper, upper]),
                                                    _DAQP_INF), dtype=float)
        self._blo = np.ascontiguousarray(np.maximum(np.concatenate([var_lower, lower]),
                                                    -_DAQP_INF), dtype=float)
        self._cold_sense = np.zeros(self._bup.size, dtype=np.int32)
        model = daqp.Model()
        flag, _ = model.setup(np.ascontiguousarray(h, dtype=float), np.zeros(self._nvar),
                              np.ascontiguousarray(a, dtype=float), self._bup, self._blo,
                              self._cold_sense.copy())
        if flag < 0:
            raise ControlSettingsError(f"DAQP setup failed (exit flag {flag}): H not positive "
                                       "definite?")
        model.settings = {"iter_limit": self._iter_limit}
        self._model = model

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        model = self._model
        if model is None:
            raise ControlSettingsError("DaqpSolver.solve before setup")
        nv = self._nvar
        np.minimum(upper, _DAQP_INF, out=self._bup[nv:])
        np.maximum(lower, -_DAQP_INF, out=self._blo[nv:])
        if self.warm_start:
            model.update(f=f, bupper=self._bup, blower=self._blo)  # type: ignore[attr-defined]
        else:
            model.update(f=f, bupper=self._bup, blower=self._blo,  # type: ignore[attr-defined]
                         sense=self._cold_sense.copy())
        y, _fval, flag, info = model.solve()  # type: ignore[attr-defined]
        status = (QpStatus.SOLVED if flag >= 1 else QpStatus.INFEASIBLE if flag == -1
                  else QpStatus.ITERATION_LIMIT if flag == -4 else QpStatus.FAILED)
        if status is QpStatus.SOLVED and not np.all(np.isfinite(y)):
            status = QpStatus.FAILED  # never hand a non-finite point on as a solution
        return QpResult(status, np.asarray(y) if status is QpStatus.SOLVED else None,
                        int(info["iterations"]), float(info["solve_time"]))

    def forget(self) -> None:
        if self._model is not None:
            self._model.update(sense=self._cold_sense.copy())  # type: ignore[attr-defined]


class OsqpSolver:
    """OSQP with the variable bounds as identity rows on top of A."""

    name = "osqp"

    def __init__(self, warm_start: bool = True, eps_abs: float = 1e-5, eps_rel: float = 1e-5,
                 max_iter: int = 4000, polish: bool = False) -> None:
        # 1e-5: the loosest that meets the design's accuracy (the first input within 1e-3 of
        # its range of a tight solve) on these QPs (measured, docs/control.md). Polishing off:
        # OSQP 1.1 prints a line per solve when there is nothing to polish, whatever `verbose`
        self.warm_start = warm_start
        self._settings = {"eps_abs": eps_abs, "eps_rel": eps_rel, "max_iter": max_iter,
                          "polishing": polish, "verbose": False, "warm_starting": warm_start}
        self._solver: object | None = None
        self._nvar = 0
        self._l = np.zeros(0)
        self._u = np.zeros(0)

    def setup(self, h: np.ndarray, a: np.ndarray, var_lower: np.ndarray,
              var_upper: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
        import osqp

        self._nvar = nv = h.shape[0]
        self._l = np.concatenate([var_lower, lower]).astype(float)
        self._u = np.concatenate([var_upper, upper]).astype(float)
        a_full = sp.vstack([sp.identity(nv, format="csc"), sp.csc_matrix(a)], format="csc")
        solver = osqp.OSQP()
        solver.setup(sp.triu(sp.csc_matrix(h), format="csc"), np.zeros(nv), a_full, self._l,
                     self._u, **self._settings)
        self._solver = solver
        st = osqp.SolverStatus
        self._codes = {int(st.OSQP_SOLVED): QpStatus.SOLVED,
                       int(st.OSQP_SOLVED_INACCURATE): QpStatus.SOLVED,
                       int(st.OSQP_PRIMAL_INFEASIBLE): QpStatus.INFEASIBLE,
                       int(st.OSQP_PRIMAL_INFEASIBLE_INACCURATE): QpStatus.INFEASIBLE,
                       int(st.OSQP_MAX_ITER_REACHED): QpStatus.ITERATION_LIMIT}

    def solve(self, f: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> QpResult:
        solver = self._solver
        if solver is None:
            raise ControlSettingsError("OsqpSolver.solve before setup")
        nv = self._nvar
        self._l[nv:] = lower
        self._u[nv:] = upper
        solver.update(q=f, l=self._l, u=self._u)  # type: ignore[attr-defined]
        with warnings.catch_warnings():  # OSQP 1.1 warns about its own status_val field
            warnings.simplefilter("ignore", PendingDeprecationWarning)
            res = solver.solve(raise_error=False)  # type: ignore[attr-defined]
            code = res.info.status_val
        status = self._codes.get(int(code), QpStatus.FAILED)
        if status is QpStatus.SOLVED and not np.all(np.isfinite(res.x)):
            status = QpStatus.FAILED
        y = np.asarray(res.x) if status is QpStatus.SOLVED else None
        return QpResult(status, y, int(res.info.iter), float(res.info.solve_time))

    def forget(self) -> None:
        if self._solver is not None:
            nv, nc = self._nvar, self._l.size
            self._solver.warm_start(x=np.zeros(nv), y=np.zeros(nc))  # type: ignore[attr-defined]


SOLVERS = ("daqp", "osqp")


def make_solver(name: str, warm_start: bool = True, tolerance: float | None = None,
                max_iter: int | None = None) -> QpSolver:
    """A solver by name: "daqp" or "osqp" (tolerance and max_iter: OSQP's eps and iterations;
    DAQP is exact up to rounding and takes an iteration limit)."""
    if name == "daqp":
        return DaqpSolver(warm_start=warm_start, iter_limit=max_iter or 1000)
    if name == "osqp":
        return OsqpSolver(warm_start=warm_start, eps_abs=tolerance or 1e-5,
                          eps_rel=tolerance or 1e-5, max_iter=max_iter or 4000)
    raise ControlSettingsError(f"unknown QP solver {name!r} (one of {', '.join(SOLVERS)})")
