"""QP solver adapters: daqp, OSQP and ProxQP behind one interface, each with a reused workspace (method.md 3).

Each ``Solver`` solves ½xᵀHx + cᵀx s.t. lb ≤ x ≤ ub, l ≤ C x ≤ u (equalities have l = u) through its library's
own API with preallocated arrays; ``make_solver(name, nv)`` builds one. The QP (``wbc.qp``) assembles the data.
- ``daqp``: dual active set, exact; the default and the reference of the tests.
- ``osqp``: ADMM with a fixed sparsity pattern (rows padded to a capacity) updated in place; default
  tolerance 1e-3 misses the step by its own size (pitfalls.md, pink#163), so eps_abs = 1e-9, eps_rel = 0.
  Polishing off: OSQP 1.1 prints "Polishing not needed" on stdout, whatever ``verbose``, after every solve
  whose solution has no active constraint. At eps_abs = 1e-9 the ADMM solution is within the QP's 1e-6 row
  tolerance (measured on the bench's mink-equivalent ticks: within 1e-7 of daqp's, 3e-13 when polished).
- ``proxqp``: proxsuite dense ProxQP with box constraints, eps_abs = 1e-9.
Every solver runs under an iteration cap and OSQP under a time limit (``TIME_LIMIT``), so a solve ends within
milliseconds.
"""

from __future__ import annotations

import daqp
import numpy as np

from wbc.errors import ConfigError

SOLVERS = ("daqp", "osqp", "proxqp")
INF = 1e20  # what the solvers read as "unbounded"
# Per-solve caps. An active-set solve of nv variables and m rows needs at most a few (nv + m) iterations; the
# ADMM and proximal solvers converge on this problem in well under a hundred (measured), so the caps only cut
# runaway solves short. ``QP.time_limit`` (s) bounds the ADMM solve (OSQP's own limit); the others' iteration
# caps bound them.
DAQP_ITERATIONS = 1000
OSQP_ITERATIONS = 4000
PROXQP_ITERATIONS = 60
PROXQP_INNER_ITERATIONS = 10
TIME_LIMIT = 5e-3

class Solver:
    """Solves ½xᵀHx + cᵀx s.t. lb ≤ x ≤ ub, l ≤ C x ≤ u (equalities have l = u), with C (m, nv) and the
    bounds stacked as daqp reads them: ``bu`` = [ub; u] and ``bl`` = [lb; l], each (nv + m,); the last
    ``n_eq`` rows are the equalities."""

    def __init__(self, nv: int, time_limit: float = TIME_LIMIT) -> None:
        self.nv = nv
        self.time_limit = time_limit

    def solve(self, H: np.ndarray, c: np.ndarray, C: np.ndarray, bu: np.ndarray, bl: np.ndarray,
              n_eq: int) -> tuple[np.ndarray | None, str]:
        raise NotImplementedError


class _Daqp(Solver):
    """daqp.solve on the stacked bound vectors as given (the QP writes them in place); equality rows by
    ``sense`` 5."""

    def __init__(self, nv: int, time_limit: float = TIME_LIMIT) -> None:
        super().__init__(nv, time_limit)
        self._sense = np.zeros(0, dtype=np.int32)
        self._n_eq = 0

    def solve(self, H, c, C, bu, bl, n_eq):
        sense = self._sense
        # daqp copies sense into its workspace and never writes it back, so it is kept until the row count
        # or the equality count changes (the equalities are the last rows)
        if sense.size != bu.size or n_eq != self._n_eq:
            sense = self._sense = np.zeros(bu.size, dtype=np.int32)
            sense[bu.size - n_eq:] = 5
            self._n_eq = n_eq
        x, _, flag, _ = daqp.solve(H, c, C, bu, bl, sense, iter_limit=DAQP_ITERATIONS)
        return (x if flag == 1 else None), f"daqp exitflag {flag}"


class _Osqp(Solver):
    """OSQP with a dense, fixed sparsity pattern: constraints [I; C padded to ``capacity`` rows]."""

    def __init__(self, nv: int, time_limit: float = TIME_LIMIT, capacity: int = 32) -> None:
        super().__init__(nv, time_limit)
        self._solver = None
        self._capacity = 0
        rows, cols = np.triu_indices(nv)
        order = np.lexsort((rows, cols))  # column-major order of the upper triangle = P's csc data order
        self._triu = (rows[order], cols[order])
        self._ensure(capacity)

    def _ensure(self, rows: int) -> None:
        if rows <= self._capacity and self._solver is not None:
            return
        import osqp
        from scipy import sparse

        if rows > self._capacity:
            self._capacity = max(rows, 2 * self._capacity, 8)
        n, cap = self.nv, self._capacity
        self._P = sparse.csc_matrix(np.triu(np.ones((n, n))))
        self._A_dense = np.zeros((n + cap, n))
        self._A_dense[:n] = np.eye(n)
        A = sparse.csc_matrix(np.ones((n + cap, n)))
        self._l, self._u = np.full(n + cap, -INF), np.full(n + cap, INF)
        self._solver = osqp.OSQP()
        self._solver.setup(self._P, np.zeros(n), A, self._l, self._u, verbose=False, eps_abs=1e-9, eps_rel=0.0,
                           eps_prim_inf=1e-9, eps_dual_inf=1e-9, polishing=False, max_iter=OSQP_ITERATIONS,
                           time_limit=self.time_limit, warm_starting=True, adaptive_rho=True)
        self._status_ok = osqp.SolverStatus.OSQP_SOLVED

    def solve(self, H, c, C, bu, bl, n_eq):
        m = C.shape[0]
        self._ensure(m)
        k = self.nv + m
        A = self._A_dense
        A[self.nv:k] = C
        A[k:] = 0.0
        self._l[:k], self._u[:k] = bl, bu
        self._l[k:], self._u[k:] = -INF, INF
        # csc data of a full pattern is column-major; P keeps the upper triangle column by column.
        self._solver.update(Px=H[self._triu], Ax=A.ravel(order="F"), q=c, l=self._l, u=self._u)
        res = self._solver.solve(raise_error=False)
        ok = res.info.status_val == self._status_ok
        if not ok:  # a failed solve leaves a poisoned state (huge duals, rho): set up afresh next time
            self._solver = None
        return (np.array(res.x) if ok else None), f"osqp {res.info.status}"


class _Proxqp(Solver):
    """proxsuite dense ProxQP with box constraints; rows padded to a capacity, equalities as l = u."""

    def __init__(self, nv: int, time_limit: float = TIME_LIMIT, capacity: int = 32) -> None:
        super().__init__(nv, time_limit)
        import proxsuite  # here, not in the first solve: the import took ~6 ms of the first tick

        self._proxqp = proxsuite.proxqp
        self._qp = None
        self._capacity = capacity

    def solve(self, H, c, C, bu, bl, n_eq):
        proxqp = self._proxqp
        m = C.shape[0]
        n = self.nv
        if self._qp is None or m > self._capacity:
            self._capacity = max(m, self._capacity)
            self._qp = proxqp.dense.QP(n, 0, self._capacity, True)
            s = self._qp.settings
            s.eps_abs, s.eps_rel, s.verbose = 1e-9, 0.0, False
            s.max_iter, s.max_iter_in = PROXQP_ITERATIONS, PROXQP_INNER_ITERATIONS
            s.initial_guess = proxqp.InitialGuess.NO_INITIAL_GUESS
            self._C = np.zeros((self._capacity, n))
            self._l, self._u = np.full(self._capacity, -INF), np.full(self._capacity, INF)
            self._solved = proxqp.QPSolverOutput.PROXQP_SOLVED
            self._initialised = False
        self._C[:m] = C
        self._C[m:] = 0.0
        self._l[:m], self._u[:m] = bl[n:], bu[n:]
        self._l[m:], self._u[m:] = -INF, INF
        args = dict(H=H, g=c, A=None, b=None, C=self._C, l=self._l, u=self._u, l_box=bl[:n], u_box=bu[:n])
        if self._initialised:
            self._qp.update(**args, update_preconditioner=True)
        else:
            self._qp.init(**args)
            self._initialised = True
        self._qp.solve()
        ok = self._qp.results.info.status == self._solved
        return (np.array(self._qp.results.x) if ok else None), f"proxqp {self._qp.results.info.status.name}"


def make_solver(name: str, nv: int, time_limit: float = TIME_LIMIT) -> Solver:
    """The solver adapter ``name`` (one of ``SOLVERS``) for ``nv`` variables."""
    if name not in SOLVERS:
        raise ConfigError(f"solver = {name!r}: expected one of {list(SOLVERS)}")
    return {"daqp": _Daqp, "osqp": _Osqp, "proxqp": _Proxqp}[name](nv, time_limit)
