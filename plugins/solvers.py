"""Built-in linear solvers for the pressure Poisson system.

Every solver implements :class:`sphlab.interfaces.Solver`:

* ``setup(A)`` builds the preconditioner / AMG hierarchy / factorisation and returns the
  time it took (seconds). ``solve`` calls it itself when it has not been called yet (or
  when the matrix changed shape); call ``setup`` again whenever A changes.
* ``solve(A, b, x0, rtol, maxiter, nullspace)`` returns ``(x, SolveInfo)``. It never
  raises for non-convergence. ``SolveInfo.residual`` is the relative residual
  ``||b - A x|| / ||b||`` recomputed explicitly after the solve, and ``info == 0``
  (converged) holds exactly when that residual is ``<= rtol``. ``info > 0`` is the
  number of iterations done without converging, ``info < 0`` a breakdown.
  A zero right-hand side (or, with a null space, one whose projection is rounding
  error, ``||P b|| <= 1e-13 ||b||``) returns x = 0 with ``info == 0``.
  ``SolveInfo.setup_seconds`` is the set-up time spent for this solve: a pending
  explicit ``setup`` call, an automatic one, and any set-up ``solve`` had to do for the
  null space (an AMG hierarchy for a different near-null space, Direct's bordered
  factorisation). A second solve that reuses the same set-up reports (about) 0.
  Iterative solvers keep their preconditioner when solve gets a different matrix of
  the same shape (it still preconditions the new A); Direct refactorises.

Singular (pure-Neumann) systems: when ``nullspace`` ``n`` is given, A is taken to be
symmetric positive semi-definite with ``A n = 0``. The right-hand side is projected onto
the range of A, ``b <- b - n (n.b)/(n.n)`` (and the reported residual is relative to this
projected b), x0 is projected orthogonally to n, Krylov preconditioners are wrapped as
``P M P`` with ``P`` that projection, and the returned x is orthogonal to n.

The AMG-CG solvers (``pyamg_rs``, ``pyamg_cg``) run CG and their cycle as one compiled
call per solve when numba is installed (``engine``; ``plugins/amg_compiled.py``), with
the same bits as pyamg's smoothers under SciPy's CG.

When the true residual of a solution a Krylov method called converged is above rtol
(the recursively updated residual drifted), the method is restarted from that x with the
iterations left (residual replacement), so ``converged`` is always honest.
"""

from __future__ import annotations

import math
import time
from typing import Any, ClassVar

import numpy as np
import pyamg
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from sphlab.interfaces import SolveInfo, Solver

from . import amg_compiled, amg_setup

__all__ = [
    "PyAMGCG",
    "PyAMGSA",
    "PyAMGRugeStuben",
    "CGJacobi",
    "CGILU",
    "BiCGStabJacobi",
    "BiCGStabILU",
    "GMRESJacobi",
    "GMRESILU",
    "Direct",
]

#: extra solver rounds (residual replacement) allowed when the true residual of a
#: "converged" iterate is still above rtol
_MAX_REFINEMENTS = 3
#: a projected right-hand side this small relative to b is rounding error: b lies in the
#: null space and x = 0
_NULL_RHS_TOL = 1e-13
#: rtol factor used in the refinement rounds, to land safely below rtol
_REFINE_MARGIN = 0.5


# --------------------------------------------------------------------------- helpers
def _as_csr(A: Any) -> sp.csr_matrix:
    """A as a float64 CSR matrix (no copy when it already is one)."""
    if isinstance(A, sp.csr_matrix) and A.dtype == np.float64:
        return A
    return sp.csr_matrix(A, dtype=np.float64)


SWEEPS = ("symmetric", "forward_backward")
#: the smoothers of ``pyamg_rs``
RS_SMOOTHERS = ("gauss_seidel", "jacobi")
#: the default weight of the damped-Jacobi smoother
JACOBI_OMEGA = 0.7
#: how pyamg_rs builds its hierarchy (``build``)
RS_BUILDS = ("lean", "pyamg")


def _check_sweep(sweep: str) -> str:
    if sweep not in SWEEPS:
        raise ValueError(f"sweep {sweep!r}; accepted: {', '.join(SWEEPS)}")
    return sweep


def _smoothers(smoother: str, sweep: str, omega: float = JACOBI_OMEGA
               ) -> tuple[tuple, tuple]:
    """pyamg pre- and post-smoother specs. ``symmetric``: a forward and a backward
    sweep on each side of the coarse correction; ``forward_backward``: a forward sweep
    before and a backward sweep after (half the smoothing work; the V-cycle stays a
    symmetric preconditioner, as CG needs). ``jacobi``: damped Jacobi with weight
    ``omega`` (as given: pyamg's ``withrho`` scaling off), one iteration on each side for
    ``forward_backward``, two for ``symmetric``."""
    if smoother == "jacobi":
        spec = ("jacobi", {"omega": float(omega), "withrho": False,
                           "iterations": 2 if sweep == "symmetric" else 1})
        return spec, spec
    if sweep == "symmetric":
        return (smoother, {"sweep": "symmetric"}), (smoother, {"sweep": "symmetric"})
    return (smoother, {"sweep": "forward"}), (smoother, {"sweep": "backward"})


def _check_omega(omega: float) -> float:
    if not (0.0 < float(omega) < 1.0):
        raise ValueError(f"omega must be in (0, 1) (the damped-Jacobi weight), got {omega}")
    return float(omega)


def _check_theta(theta: float) -> float:
    """The classical strength threshold of ``pyamg_rs``: a number in [0, 1)."""
    if isinstance(theta, bool) or not isinstance(theta, (int, float)) \
            or not (0.0 <= float(theta) < 1.0):
        raise ValueError(f"theta (the classical strength threshold) must be a number in "
                         f"[0, 1), e.g. 0.25 (pyamg's default) or 0.05, got {theta!r}")
    return float(theta)


def _check_max_coarse(max_coarse: int) -> int:
    """The largest coarsest level an AMG hierarchy stops at: an integer >= 1."""
    if isinstance(max_coarse, bool) or not isinstance(max_coarse, (int, np.integer)) \
            or max_coarse < 1:
        raise ValueError(f"max_coarse (rows of the coarsest level, solved by its "
                         f"pseudo-inverse) must be an integer >= 1, e.g. 10 or 300, "
                         f"got {max_coarse!r}")
    return int(max_coarse)


def _check_drop(theta: float) -> float:
    if not (0.0 <= theta < 1.0):
        raise ValueError(f"hierarchy_drop must be in [0, 1), got {theta}")
    return theta


CYCLES = ("V", "W", "F", "AMLI")


def _check_cycle(cycle: str, accel: str | None) -> str:
    """The cycle name (V, W, F, AMLI); CG needs a symmetric preconditioner, which the
    F- and AMLI-cycles are not."""
    name = str(cycle).upper()
    if name not in CYCLES:
        raise ValueError(f"cycle must be one of {', '.join(CYCLES)}, got {cycle!r}")
    if accel == "cg" and name in ("F", "AMLI"):
        raise ValueError(f"cycle = {cycle!r} is not a symmetric preconditioner, which CG "
                         "needs: use cycle 'V' or 'W', or pyamg_rs with accel 'gmres' or "
                         "'bicgstab'")
    return name


def _filtered(A: sp.csr_matrix, theta: float) -> sp.csr_matrix:
    """A with its weak off-diagonal entries lumped onto the diagonal: (i, j) is dropped
    when |a_ij| < theta sqrt(m_i m_j), m_i = max_k!=i |a_ik| (a symmetric rule), and
    a_ii += a_ij, so row sums (and a constant null space) are kept. The hierarchy of a
    filtered matrix preconditions A itself; its smoothing costs fewer nonzeros."""
    A = _pruned(A)
    n = A.shape[0]
    rows = np.repeat(np.arange(n), np.diff(A.indptr))
    off = rows != A.indices
    mag = np.where(off, np.abs(A.data), 0.0)
    m = np.zeros(n)
    np.maximum.at(m, rows, mag)
    drop = off & (mag < theta * np.sqrt(m[rows] * m[A.indices]))
    if not drop.any():
        return A
    lump = np.bincount(rows[drop], weights=A.data[drop], minlength=n)
    keep = ~drop
    F = sp.csr_matrix((A.data[keep], A.indices[keep], np.concatenate(
        [[0], np.cumsum(np.bincount(rows[keep], minlength=n))])), shape=A.shape)
    F = F + sp.diags(lump, format="csr")
    F.sort_indices()
    return F


def _preconditioner(ml: pyamg.multilevel.MultilevelSolver,
                    cycle: str) -> sla.LinearOperator:
    """One multigrid cycle from a zero guess as a LinearOperator.

    V-, W- and F-cycles are applied here with the same operations in the same order as
    ``ml.aspreconditioner(cycle=...)`` (pyamg's ``MultilevelSolver.__solve``: same bits),
    without the two fine-level residual norms that ``ml.solve(maxiter=1)`` computes
    around each cycle: two matrix-vector products of the finest matrix per application
    (about a fifth of a V-cycle). An F-cycle visits a coarse level with an F-cycle and then
    a V-cycle (about 1.5 V-cycles of work at an operator complexity of 1.55); it is not a
    symmetric operator, so CG does not take it (:func:`_check_cycle`). Other cycles
    (AMLI) go through pyamg."""
    cycle = str(cycle).upper()
    if cycle not in ("V", "W", "F") or len(ml.levels) < 2:
        return ml.aspreconditioner(cycle=cycle)
    mv = _Cycle(ml, cycle)
    return sla.LinearOperator(ml.levels[0].A.shape, matvec=mv, rmatvec=mv, dtype=np.float64)


class _Cycle:
    """The cycle of :func:`_preconditioner` (a class, not a recursive closure: a closure
    that calls itself is a reference cycle, which kept a replaced hierarchy alive until
    Python's cyclic collector ran: 0.4 GiB at 10^6 particles)."""

    def __init__(self, ml: pyamg.multilevel.MultilevelSolver, cycle: str) -> None:
        self.ml = ml
        self.cycle = cycle
        self.last = len(ml.levels) - 2

    def solve(self, lvl: int, x: np.ndarray, b: np.ndarray, kind: str) -> None:
        levels = self.ml.levels
        level = levels[lvl]
        A = level.A
        level.presmoother(A, x, b)
        coarse_b = level.R @ (b - A @ x)
        coarse_x = np.zeros_like(coarse_b)
        if lvl == self.last:
            coarse_x[:] = self.ml.coarse_solver(levels[-1].A, coarse_b)
        elif kind == "V":
            self.solve(lvl + 1, coarse_x, coarse_b, "V")
        elif kind == "W":
            self.solve(lvl + 1, coarse_x, coarse_b, "W")
            self.solve(lvl + 1, coarse_x, coarse_b, "W")
        else:  # F
            self.solve(lvl + 1, coarse_x, coarse_b, "F")
            self.solve(lvl + 1, coarse_x, coarse_b, "V")
        x += level.P @ coarse_x
        level.postsmoother(A, x, b)

    def __call__(self, b: np.ndarray) -> np.ndarray:
        b = np.ravel(np.asarray(b, dtype=np.float64))
        x = np.zeros_like(b)
        self.solve(0, x, b, self.cycle)
        return x


#: singular values of the coarsest matrix below this fraction of the finest matrix's largest
#: diagonal entry are treated as zero by the coarse solve
COARSE_CUTOFF = 1e-10


def _coarse_solver(A: sp.csr_matrix) -> tuple[str, dict[str, float]]:
    """pyamg's dense pseudo-inverse with an absolute cutoff on the scale of A.

    The Galerkin hierarchy of a pure-Neumann matrix keeps its constant null space down to
    the coarsest level; when that level is 1 x 1 its one entry is zero up to rounding
    (~1e-16 of A), and the default relative cutoff keeps it: the coarse correction is then
    ~1e16, which wrecked stand-alone V-cycles at random (3 systems in 16). With the cutoff
    at ``COARSE_CUTOFF`` times max |A_ii| that mode is dropped; a regular coarsest level
    is inverted as before (its singular values are far above the cutoff)."""
    d = np.abs(A.diagonal())
    scale = float(d.max()) if d.size else 0.0
    return ("pinv", {"atol": COARSE_CUTOFF * scale})


def _pruned(A: sp.csr_matrix) -> sp.csr_matrix:
    """A without explicit zeros (A itself when it has none)."""
    if A.nnz and not np.all(A.data):
        A = A.copy()
        A.eliminate_zeros()
    return A


class _Projector:
    """Orthogonal projection onto the complement of a null-space vector n."""

    def __init__(self, n: np.ndarray) -> None:
        n = np.asarray(n, dtype=np.float64).ravel()
        nn = float(n @ n)
        if not np.isfinite(nn) or nn == 0.0:
            raise ValueError("nullspace vector must be finite and non-zero")
        self.n = n
        self.unit = n / math.sqrt(nn)

    def __call__(self, v: np.ndarray) -> np.ndarray:
        return v - self.unit * (self.unit @ v)


def _same_direction(u: np.ndarray | None, v: np.ndarray | None) -> bool:
    """Whether two unit vectors (None meaning the normalised constant) are parallel."""
    if u is None and v is None:
        return True
    if u is None or v is None:
        w = v if u is None else u
        c = np.full_like(w, 1.0 / math.sqrt(w.size))
        return abs(abs(float(c @ w)) - 1.0) < 1e-12
    return u.shape == v.shape and abs(abs(float(u @ v)) - 1.0) < 1e-12


def _project_operator(M: sla.LinearOperator | None, proj: _Projector | None,
                      n: int) -> sla.LinearOperator | None:
    """``P M P`` (or just ``P`` without M) when a null space is given, else M."""
    if proj is None:
        return M
    if M is None:
        return sla.LinearOperator((n, n), matvec=proj, dtype=np.float64)

    def mv(v: np.ndarray) -> np.ndarray:
        return proj(np.ravel(M.matvec(proj(np.ravel(v)))))

    return sla.LinearOperator((n, n), matvec=mv, rmatvec=mv, dtype=np.float64)


def _jacobi_operator(A: sp.csr_matrix) -> sla.LinearOperator:
    d = A.diagonal().astype(np.float64)
    d[d == 0.0] = 1.0
    inv = 1.0 / d
    return sla.LinearOperator(A.shape, matvec=lambda v: inv * np.ravel(v), dtype=np.float64)


def _ilu_operator(A: sp.csr_matrix, drop_tol: float, fill_factor: float,
                  symmetric_mode: bool = True,
                  symmetric_factor: bool = False) -> sla.LinearOperator:
    """ILU preconditioner (SuperLU ``spilu``).

    ``symmetric_mode`` uses a symmetric ordering (MMD on A^T + A), no partial pivoting and
    SuperLU's SymmetricMode. The threshold dropping still treats L and U differently, so
    M = L U is only nearly symmetric (||M^-1 - M^-T|| / ||M^-1|| ~ 2e-3 on the contract
    suite's Poisson systems). ``symmetric_factor`` (what CG gets) keeps the unit lower
    factor L and the pivots d = diag(U) of the same factorisation and applies
    M = P^T L diag(|d|) L^T P (P the symmetric ordering), symmetric to round-off and
    positive definite; it is as close to A as L U (||M - A|| / ||A|| 5e-5 against 1e-4 on
    the jittered 24^2 system). On a singular Neumann matrix the last pivot can be small;
    the ``P M P`` wrapping applied when a null space is given removes that mode. Should
    the factorisation fail (exactly singular), the *preconditioner* (never the system) is
    built from a slightly shifted matrix.
    """
    if symmetric_factor and not symmetric_mode:
        raise ValueError("symmetric_factor needs symmetric_mode (a symmetric ordering "
                         "without pivoting)")
    Ac = A.tocsc()
    kw: dict[str, Any] = {"drop_tol": drop_tol, "fill_factor": fill_factor}
    if symmetric_mode:
        kw.update(permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    try:
        ilu = sla.spilu(Ac, **kw)
    except RuntimeError:
        shift = 1e-10 * max(float(np.abs(Ac.diagonal()).max(initial=0.0)), 1.0)
        ilu = sla.spilu((Ac + shift * sp.identity(Ac.shape[0], format="csc")).tocsc(), **kw)
    if symmetric_factor:
        return _ldlt_operator(ilu)
    return sla.LinearOperator(A.shape, matvec=lambda v: ilu.solve(np.ravel(v)),
                              dtype=np.float64)


def _ldlt_operator(ilu: Any) -> sla.LinearOperator:
    """M^-1 v = P^T L^-T diag(|d|)^-1 L^-1 P v from an ILU ``P A P^T ~ L U`` taken in
    symmetric mode (perm_r == perm_c), d = diag(U): an exactly symmetric, positive
    definite preconditioner. The triangular solves go through a SuperLU object of L itself
    (natural ordering, no pivoting: its factors are L and the identity, no fill), which
    solves L y = c and L^T y = c at the speed of ``ilu.solve``."""
    perm = np.asarray(ilu.perm_r)
    if not np.array_equal(perm, np.asarray(ilu.perm_c)):
        raise RuntimeError("the symmetric-mode ILU pivoted (perm_r != perm_c)")
    Lf = ilu.L.tocsc()
    d = np.abs(np.asarray(ilu.U.diagonal(), dtype=np.float64))
    d = np.maximum(d, 1e-12 * float(d.max(initial=1.0)))
    lu = sla.splu(Lf, permc_spec="NATURAL", diag_pivot_thresh=0.0,
                  options={"SymmetricMode": True})
    natural = np.arange(len(d))
    if np.array_equal(lu.perm_r, natural) and np.array_equal(lu.perm_c, natural):
        def lower(c: np.ndarray) -> np.ndarray:
            return lu.solve(c)

        def upper(c: np.ndarray) -> np.ndarray:
            return lu.solve(c, trans="T")
    else:  # pragma: no cover - SuperLU kept the order above in every case measured
        Lr, LTr = Lf.tocsr(), Lf.T.tocsr()

        def lower(c: np.ndarray) -> np.ndarray:
            return sla.spsolve_triangular(Lr, c, lower=True, unit_diagonal=True)

        def upper(c: np.ndarray) -> np.ndarray:
            return sla.spsolve_triangular(LTr, c, lower=False, unit_diagonal=True)

    def mv(v: np.ndarray) -> np.ndarray:
        c = np.empty(len(d))
        c[perm] = np.ravel(v)
        return upper(lower(c) / d)[perm]

    n = len(d)
    return sla.LinearOperator((n, n), matvec=mv, rmatvec=mv, dtype=np.float64)


def _krylov(method: str, A: sp.csr_matrix, b: np.ndarray, x0: np.ndarray, rtol: float,
            maxiter: int, M: sla.LinearOperator | None,
            restart: int = 50) -> tuple[np.ndarray, int, int]:
    """One SciPy Krylov run; returns (x, scipy info, iterations done).

    For GMRES ``maxiter`` counts inner iterations (a restart cycle is cut short to stay
    within it).
    """
    count = [0]

    def cb(_: Any) -> None:
        count[0] += 1

    if method == "cg":
        x, info = sla.cg(A, b, x0=x0, rtol=rtol, atol=0.0, maxiter=maxiter, M=M, callback=cb)
    elif method == "bicgstab":
        # scipy's bicgstab returns after a converged half step without calling back, so
        # the callback undercounts by one there; each iteration applies A once before the
        # half-step test and once after it: count the products instead (the first one
        # forms the initial residual when x0 is not zero)
        products = [0]

        def A_counted(v: np.ndarray) -> np.ndarray:
            products[0] += 1
            return A @ v

        op = sla.LinearOperator(A.shape, matvec=A_counted, dtype=A.dtype)
        x, info = sla.bicgstab(op, b, x0=x0, rtol=rtol, atol=0.0, maxiter=maxiter, M=M,
                               callback=cb)
        inner = products[0] - (1 if x0 is not None and np.any(x0) else 0)
        count[0] = max(count[0], (inner + 1) // 2)
    elif method == "gmres":
        # one restart cycle per scipy call, each of at most the inner iterations left:
        # ``maxiter`` bounds the inner iterations exactly (a cycle whose residual estimate
        # converged but whose true residual did not is followed by another, as scipy's own
        # restart would, only never past maxiter)
        x = np.array(x0, dtype=np.float64, copy=True) if x0 is not None else None
        info = 1
        while count[0] < maxiter:
            before = count[0]
            rs = max(1, min(int(restart), maxiter - before))
            x, info = sla.gmres(A, b, x0=x, rtol=rtol, atol=0.0, restart=rs, maxiter=1,
                                M=M, callback=cb, callback_type="pr_norm")
            if info <= 0 or count[0] == before:  # converged, breakdown, or no progress
                break
        if info > 0:
            info = count[0]
    else:  # pragma: no cover - guarded by the constructors
        raise ValueError(f"unknown Krylov method {method!r}")
    return np.asarray(x, dtype=np.float64), int(info), count[0]


# --------------------------------------------------------------------------- base
class _BaseSolver(Solver):
    """Shared solve driver: projection, explicit residual, honest convergence flag."""

    def __init__(self, rtol: float = 1e-8, maxiter: int = 500) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self._ready = False
        self._shape: tuple[int, int] | None = None
        self._pending_setup = 0.0

    #: whether solve measures the initial residual and reports the convergence rate to
    #: ``_observe`` (the AMG solvers' rebuild rule)
    _tracks_rate: ClassVar[bool] = False

    # -- to implement
    def _setup(self, A: sp.csr_matrix) -> None:
        raise NotImplementedError

    def _observe(self, iterations: int, res_start: float, res: float) -> None:
        """What one solve did: iterations, relative residual at x0 and at the end."""

    def _wants_setup(self) -> bool:
        """Whether the next solve must call ``setup`` with its matrix first."""
        return False

    def _prepare(self, A: sp.csr_matrix, proj: _Projector | None) -> None:
        """Extra set-up that depends on the null space (timed as set-up)."""

    def _run(self, A: sp.csr_matrix, b: np.ndarray, x0: np.ndarray, rtol: float,
             maxiter: int, proj: _Projector | None) -> tuple[np.ndarray, int, int]:
        """One solver round from x0: (x, raw info, iterations)."""
        raise NotImplementedError

    # -- the interface
    def setup(self, A: sp.spmatrix) -> float:
        t0 = time.perf_counter()
        A = _as_csr(A)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square, got shape {A.shape}")
        self._setup(A)
        self._shape = A.shape
        self._ready = True
        dt = time.perf_counter() - t0
        self._pending_setup += dt
        return dt

    def solve(
        self,
        A: sp.spmatrix,
        b: np.ndarray,
        x0: np.ndarray | None = None,
        rtol: float | None = None,
        maxiter: int | None = None,
        nullspace: np.ndarray | None = None,
    ) -> tuple[np.ndarray, SolveInfo]:
        rtol = float(self.rtol if rtol is None else rtol)
        maxiter = int(self.maxiter if maxiter is None else maxiter)
        A = _as_csr(A)
        n = A.shape[0]
        b = np.asarray(b, dtype=np.float64).ravel()
        if A.shape != (n, n) or b.shape != (n,):
            raise ValueError(f"shape mismatch: A {A.shape}, b {b.shape}")
        proj = None
        if nullspace is not None:
            proj = _Projector(nullspace)
            if proj.n.shape != (n,):
                raise ValueError(f"nullspace must have shape ({n},), got {proj.n.shape}")

        if not self._ready or self._shape != A.shape or self._wants_setup():
            self.setup(A)
        t0 = time.perf_counter()
        self._prepare(A, proj)
        setup_seconds = self._pending_setup + (time.perf_counter() - t0)
        self._pending_setup = 0.0

        t0 = time.perf_counter()
        b_norm_in = float(np.linalg.norm(b))
        if not np.isfinite(b_norm_in):
            return np.zeros(n), SolveInfo(-1, 0, float("nan"), setup_seconds,
                                          time.perf_counter() - t0)
        if proj is not None:
            b = proj(b)
        bnorm = float(np.linalg.norm(b))
        if bnorm <= _NULL_RHS_TOL * b_norm_in or bnorm == 0.0:
            # zero right-hand side, or one lying in the null space to rounding: x = 0;
            # the residual is then reported relative to the unprojected b
            res0 = bnorm / b_norm_in if b_norm_in > 0.0 else 0.0
            return np.zeros(n), SolveInfo(0, 0, res0, setup_seconds, time.perf_counter() - t0)
        if x0 is None:
            x = np.zeros(n)
        else:
            x = np.array(x0, dtype=np.float64).ravel()
            if x.shape != (n,):
                raise ValueError(f"x0 must have shape ({n},), got {x.shape}")
            if proj is not None:
                x = proj(x)

        res_start = (float(np.linalg.norm(b - A @ x)) / bnorm if self._tracks_rate
                     else float("nan"))
        iters = 0
        raw = 0
        res = float("nan")
        round_rtol = rtol
        for _ in range(1 + _MAX_REFINEMENTS):
            left = maxiter - iters if self.iterative else 1
            if left <= 0:
                break
            x_new, raw, k = self._run(A, b, x, round_rtol, left, proj)
            iters += k
            if np.all(np.isfinite(x_new)):
                x = x_new
                if proj is not None:
                    x = proj(x)
            else:
                raw = raw if raw < 0 else -1
            res = float(np.linalg.norm(b - A @ x)) / bnorm
            # stop unless the method claimed convergence but the true residual disagrees
            if res <= rtol or raw != 0 or not self.iterative:
                break
            round_rtol = _REFINE_MARGIN * rtol
        if not np.isfinite(res) or not np.all(np.isfinite(x)):
            res = float(np.linalg.norm(b - A @ x)) / bnorm
        if self._tracks_rate:
            self._observe(iters, res_start, res)
        if res <= rtol:
            info = 0
        elif raw < 0:
            info = raw
        else:
            info = max(iters, 1)
        return x, SolveInfo(info=info, iterations=iters, residual=res,
                            setup_seconds=setup_seconds,
                            solve_seconds=time.perf_counter() - t0)


# --------------------------------------------------------------------------- scipy Krylov
class _KrylovSolver(_BaseSolver):
    method: ClassVar[str] = "cg"
    restart: int = 50

    def __init__(self, rtol: float = 1e-8, maxiter: int = 500) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self._M: sla.LinearOperator | None = None

    def _preconditioner(self, A: sp.csr_matrix) -> sla.LinearOperator | None:
        raise NotImplementedError

    def _setup(self, A: sp.csr_matrix) -> None:
        self._M = self._preconditioner(A)

    def _run(self, A, b, x0, rtol, maxiter, proj):
        M = _project_operator(self._M, proj, A.shape[0])
        return _krylov(self.method, A, b, x0, rtol, maxiter, M, self.restart)


class _JacobiMixin:
    def _preconditioner(self, A: sp.csr_matrix) -> sla.LinearOperator:
        return _jacobi_operator(A)


class _ILUMixin:
    drop_tol: float
    fill_factor: float
    symmetric_mode: bool
    #: apply the symmetric L diag(d) L^T form of the factorisation (CG needs it)
    _symmetric_factor: ClassVar[bool] = False

    def _preconditioner(self, A: sp.csr_matrix) -> sla.LinearOperator:
        return _ilu_operator(A, self.drop_tol, self.fill_factor, self.symmetric_mode,
                             symmetric_factor=self._symmetric_factor)


class CGJacobi(_JacobiMixin, _KrylovSolver):
    """Conjugate gradients with a Jacobi (diagonal) preconditioner."""

    description: ClassVar[str] = "SciPy conjugate gradients, Jacobi (diagonal) preconditioner"
    requires_symmetric: ClassVar[bool] = True
    requires_definite: ClassVar[bool] = True
    iterative: ClassVar[bool] = True
    method: ClassVar[str] = "cg"

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)


class CGILU(_ILUMixin, _KrylovSolver):
    """Conjugate gradients with an incomplete-LU preconditioner (SuperLU ``spilu``).

    CG needs a symmetric positive definite preconditioner: the ILU is taken with a
    symmetric ordering and no pivoting (``symmetric_mode``, required) and applied in its
    symmetric form M = P^T L diag(|d|) L^T P (``_ldlt_operator``: symmetric to round-off,
    where L U itself is off by ~2e-3); with the default drop tolerance it converges in a
    few iterations. SuperLU's default ILU (``symmetric_mode=False``: COLAMD, partial
    pivoting) has no symmetric form and is refused; bicgstab_ilu and gmres_ilu take it.
    """

    description: ClassVar[str] = ("SciPy conjugate gradients, symmetric incomplete-LU "
                                  "(spilu, L diag(d) L^T) preconditioner")
    requires_symmetric: ClassVar[bool] = True
    requires_definite: ClassVar[bool] = True
    iterative: ClassVar[bool] = True
    method: ClassVar[str] = "cg"
    _symmetric_factor: ClassVar[bool] = True

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, drop_tol: float = 1e-4,
                 fill_factor: float = 10, symmetric_mode: bool = True) -> None:
        if not symmetric_mode:
            raise ValueError("symmetric_mode = False (SuperLU's pivoting ILU) gives CG a "
                             "non-symmetric preconditioner; accepted: symmetric_mode = true, "
                             "or bicgstab_ilu / gmres_ilu for the pivoting ILU")
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.drop_tol = drop_tol
        self.fill_factor = fill_factor
        self.symmetric_mode = symmetric_mode


class BiCGStabJacobi(_JacobiMixin, _KrylovSolver):
    """BiCGStab with a Jacobi (diagonal) preconditioner."""

    description: ClassVar[str] = "SciPy BiCGStab, Jacobi (diagonal) preconditioner"
    requires_symmetric: ClassVar[bool] = False
    iterative: ClassVar[bool] = True
    method: ClassVar[str] = "bicgstab"

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)


class BiCGStabILU(_ILUMixin, _KrylovSolver):
    """BiCGStab with an incomplete-LU preconditioner (SuperLU ``spilu``)."""

    description: ClassVar[str] = "SciPy BiCGStab, incomplete-LU (spilu) preconditioner"
    requires_symmetric: ClassVar[bool] = False
    iterative: ClassVar[bool] = True
    method: ClassVar[str] = "bicgstab"

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, drop_tol: float = 1e-4,
                 fill_factor: float = 10, symmetric_mode: bool = True) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.drop_tol = drop_tol
        self.fill_factor = fill_factor
        self.symmetric_mode = symmetric_mode


class GMRESJacobi(_JacobiMixin, _KrylovSolver):
    """Restarted GMRES with a Jacobi preconditioner; ``maxiter`` counts inner iterations
    (rounded up to whole restart cycles)."""

    description: ClassVar[str] = "SciPy restarted GMRES, Jacobi (diagonal) preconditioner"
    requires_symmetric: ClassVar[bool] = False
    iterative: ClassVar[bool] = True
    method: ClassVar[str] = "gmres"

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, restart: int = 50) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.restart = restart


class GMRESILU(_ILUMixin, _KrylovSolver):
    """Restarted GMRES with an incomplete-LU preconditioner; ``maxiter`` counts inner
    iterations (rounded up to whole restart cycles)."""

    description: ClassVar[str] = "SciPy restarted GMRES, incomplete-LU (spilu) preconditioner"
    requires_symmetric: ClassVar[bool] = False
    iterative: ClassVar[bool] = True
    method: ClassVar[str] = "gmres"

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, restart: int = 50,
                 drop_tol: float = 1e-4, fill_factor: float = 10,
                 symmetric_mode: bool = True) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.restart = restart
        self.drop_tol = drop_tol
        self.fill_factor = fill_factor
        self.symmetric_mode = symmetric_mode


# --------------------------------------------------------------------------- pyamg
class _AMGSolver(_BaseSolver):
    """AMG hierarchy management.

    The hierarchy is rebuilt on every ``rebuild_every``-th ``setup`` call. A ``solve``
    with a matrix of the same shape keeps the hierarchy it has: it preconditions the
    *new* matrix (never solves the old one). With ``rebuild_growth = g > 0`` the solver
    watches how well it does: the cost of a solve is measured as iterations per decade
    of residual reduction, and when a solve with a reused hierarchy needs more than g
    times that of the first solve after the last build, the next solve rebuilds the
    hierarchy from its own matrix (timed as set-up). A reused hierarchy that fails to
    converge is rebuilt at once and the solve continues from where it stopped.
    ``rebuild_growth = 0`` keeps a hierarchy until ``setup`` rebuilds it.
    """

    rebuild_every: int = 1
    rebuild_growth: float = 0.0
    #: whether the hierarchy uses a near-null-space B (smoothed aggregation)
    _uses_B: ClassVar[bool] = False
    _tracks_rate: ClassVar[bool] = True

    def __init__(self, rtol: float = 1e-8, maxiter: int = 500) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self._ml: pyamg.multilevel.MultilevelSolver | None = None
        self._ml_shape: tuple[int, int] | None = None
        self._ml_matrix: sp.csr_matrix | None = None
        self._ml_B: np.ndarray | None = None  # unit vector, None = constant
        self._want_B: np.ndarray | None = None
        self._n_setups = 0
        self._M: sla.LinearOperator | None = None
        self._base_rate: float | None = None  # iterations per decade after the build
        self._stale = False
        self._exact_next = False  # the next build ignores hierarchy_drop (after a failure)
        self._ml_exact = True
        self._rng_at_build = None
        #: hierarchies built so far (setup, adaptive rule, failed solves)
        self.n_builds = 0
        self._compiled: amg_compiled.CompiledCycle | None = None
        #: why the current hierarchy runs on pyamg's path and not the compiled one
        #: (None when it runs compiled, or before the first build)
        self.engine_fallback: str | None = None

    def _build(self, A: sp.csr_matrix) -> pyamg.multilevel.MultilevelSolver:
        raise NotImplementedError

    def _rebuild(self, A: sp.csr_matrix) -> None:
        # explicit zeros (a fixed sparsity pattern with pairs out of range) would count
        # as connections in the strength graph: build from the pruned matrix
        theta = 0.0 if self._exact_next else float(getattr(self, "hierarchy_drop", 0.0))
        if self._exact_next and self._rng_at_build is not None:
            # the redo after a failure draws the random start vectors of pyamg's spectral
            # radius estimates that the failed build drew: it builds the hierarchy an
            # unfiltered solver would have built, whatever the failed attempt consumed
            np.random.set_state(self._rng_at_build)
        self._exact_next = False
        self._rng_at_build = np.random.get_state() if theta > 0 else None
        # the old hierarchy goes before the new one is built (0.4 GiB at 10^6 particles)
        self._ml = self._M = self._ml_matrix = self._compiled = None
        A0 = _filtered(A, theta) if theta > 0 else _pruned(A)
        self._ml = self._build(A0)
        self._ml_exact = theta <= 0  # the finest level is A itself (zeros aside)
        self._ml_shape = A.shape
        # the finest matrix, kept for the freshness test (not A: a copy of A alive beside
        # the pruned one would cost its size again at 10^6 particles)
        self._ml_matrix = A0 if self._ml_exact else None
        self._ml_B = self._want_B
        self._M = _preconditioner(self._ml, self.cycle)
        self._compiled = self._compile(self._ml)
        self._base_rate = None
        self._stale = False
        self.n_builds += 1

    def _compile(self, ml: pyamg.multilevel.MultilevelSolver
                 ) -> amg_compiled.CompiledCycle | None:
        """The compiled cycle of a new hierarchy, or None (pyamg's path; the reason in
        ``engine_fallback``)."""
        engine = getattr(self, "engine", "pyamg")
        if amg_compiled.resolve_engine(engine) != "numba":
            self.engine_fallback = f"engine {engine!r}"
            return None
        accel = self.accel if hasattr(self, "accel") else getattr(self, "_cycle_accel", "cg")
        if accel != "cg":
            self.engine_fallback = f"accel {accel!r} (the compiled path runs CG)"
            return None
        why = amg_compiled.unsupported(ml, self.cycle)
        self.engine_fallback = why
        return None if why is not None else amg_compiled.CompiledCycle(ml, self.cycle)

    @property
    def engine_used(self) -> str:
        """What runs the solves of the current hierarchy: ``numba`` or ``pyamg``."""
        return "numba" if self._compiled is not None else "pyamg"

    def _cg(self, A, b, x0, rtol, maxiter, proj):
        """CG preconditioned by the cycle: the compiled solve where the hierarchy has
        one, else SciPy's cg with the cycle as a LinearOperator (the same bits)."""
        if self._compiled is not None:
            from sphlab import pairloops

            return self._compiled.cg(A, b, x0, rtol, maxiter,
                                     None if proj is None else proj.unit,
                                     threads=pairloops.threads())
        M = _project_operator(self._M, proj, A.shape[0])
        return _krylov("cg", A, b, x0, rtol, maxiter, M)

    def setup_matrix(self) -> sp.csr_matrix | None:
        """The finest matrix of the hierarchy (A without its explicit zeros, from which
        the hierarchy is rebuilt alike); None for a hierarchy of a filtered matrix."""
        return self._ml_matrix if self._ml is not None and self._ml_exact else None

    def _observe(self, iterations: int, res_start: float, res: float) -> None:
        if iterations <= 0 or not (res > 0.0) or not (res_start > res):
            return
        rate = iterations / math.log10(res_start / res)
        if self._base_rate is None:
            self._base_rate = rate
        elif self.rebuild_growth > 0 and rate > self.rebuild_growth * self._base_rate:
            self._stale = True

    def solve(self, A, b, x0=None, rtol=None, maxiter=None, nullspace=None):
        x, info = super().solve(A, b, x0=x0, rtol=rtol, maxiter=maxiter,
                                nullspace=nullspace)
        if info.converged or self.rebuild_growth <= 0 or info.info < 0:
            return x, info
        A = _as_csr(A)
        if self._ml is None or (self._fresh(A) and self._ml_exact):
            return x, info
        # the hierarchy (reused, or of a filtered matrix) did not get there: rebuild it
        # from this matrix itself (through setup, as every build) and go on with the
        # iterations left, from x unless x is worse than the start
        self._stale = True
        self._exact_next = True
        left = int(self.maxiter if maxiter is None else maxiter) - info.iterations
        if left <= 0:
            return x, info  # the next solve starts with the new hierarchy
        start = x if info.residual < 1.0 else x0
        x, info2 = super().solve(A, b, x0=start, rtol=rtol, maxiter=left,
                                 nullspace=nullspace)
        return x, SolveInfo(info=info2.info if info2.info <= 0 else info.iterations
                            + info2.iterations, iterations=info.iterations + info2.iterations,
                            residual=info2.residual,
                            setup_seconds=info.setup_seconds + info2.setup_seconds,
                            solve_seconds=info.solve_seconds + info2.solve_seconds)

    def _setup(self, A: sp.csr_matrix) -> None:
        k = max(1, int(self.rebuild_every))
        due = self._n_setups % k == 0
        self._n_setups += 1
        if self._ml is None or self._ml_shape != A.shape or due or self._stale:
            self._rebuild(A)

    def _wants_setup(self) -> bool:
        return self._stale

    def _prepare(self, A: sp.csr_matrix, proj: _Projector | None) -> None:
        if not self._uses_B or proj is None:
            return
        if not _same_direction(self._ml_B, proj.unit):
            # the hierarchy was built for another near-null space: rebuild with this one
            self._want_B = proj.unit.copy()
            self._rebuild(A)

    def _B(self) -> np.ndarray | None:
        return None if self._want_B is None else self._want_B.reshape(-1, 1)

    def _fresh(self, A: sp.csr_matrix) -> bool:
        """Whether the hierarchy's finest matrix is A itself."""
        H = self._ml_matrix
        if H is None or not getattr(self, "_ml_exact", True):
            return False
        if H is A:
            return True
        if H.shape == A.shape and H.nnz != A.nnz:
            A = _pruned(A)
        return (H.shape == A.shape and H.nnz == A.nnz and np.array_equal(H.indptr, A.indptr)
                and np.array_equal(H.indices, A.indices) and np.array_equal(H.data, A.data))

    def _standalone(self, A, b, x0, rtol, maxiter, proj):
        """AMG cycles without acceleration."""
        if maxiter <= 0:
            return x0, 1, 0
        if self._fresh(A):
            res: list[float] = []
            x, info = self._ml.solve(b, x0=x0, tol=rtol, maxiter=maxiter, cycle=self.cycle,
                                     accel=None, residuals=res, return_info=True)
            return np.asarray(x, dtype=np.float64).ravel(), int(info), max(len(res) - 1, 0)
        # stale hierarchy: the cycle of the old matrix corrects the new one,
        # x <- x + a M (b - A x), with the minimal-residual step a (the plain step a = 1
        # diverges once the new A is much stiffer than the one the hierarchy was built for)
        bnorm = float(np.linalg.norm(b))
        x = x0.copy()
        r = b - A @ x
        for it in range(1, maxiter + 1):
            d = np.ravel(self._M.matvec(r))
            if proj is not None:
                d = proj(d)
            Ad = A @ d
            AdAd = float(Ad @ Ad)
            if not np.isfinite(AdAd) or AdAd == 0.0:
                return x, -1, it
            a = float(r @ Ad) / AdAd
            x = x + a * d
            r = r - a * Ad
            if float(np.linalg.norm(r)) < rtol * bnorm:
                r = b - A @ x  # confirm with the true residual
                if float(np.linalg.norm(r)) < rtol * bnorm:
                    return x, 0, it
        return x, maxiter, maxiter


class PyAMGCG(_AMGSolver):
    """Conjugate gradients preconditioned by one smoothed-aggregation V-cycle (pyamg).

    ``rebuild_every = k`` rebuilds the hierarchy on every k-th ``setup`` call only; in
    between, the previous hierarchy preconditions CG on the new matrix. ``solve`` on a
    new matrix of the same shape reuses the hierarchy; ``rebuild_growth`` (default 1.5)
    rebuilds it when its convergence degrades (see :class:`_AMGSolver`). ``sweep``:
    ``symmetric`` or ``forward_backward`` smoothing. ``hierarchy_drop = theta`` builds the
    hierarchy from K with the off-diagonal entries below theta sqrt(max_i max_j) lumped
    onto the diagonal (row sums kept): for SPH matrices the outer neighbours carry a few
    per cent of a row, and dropping them (theta = 0.1) cut the solve time by about 40 %
    on the spin-down (CG still solves K itself; docs/performance.md). A solve
    that fails with a filtered hierarchy is redone with one of K itself. With a null
    space, the hierarchy is built with ``B = nullspace``. ``engine`` (``auto``, ``pyamg``,
    ``numba``) as for :class:`PyAMGRugeStuben` (the compiled path applies pyamg's
    ``bsr_gauss_seidel`` on the hierarchy's 1 x 1-block BSR levels); :class:`PyAMGSA`'s
    stand-alone cycles always run on pyamg.
    """

    description: ClassVar[str] = "CG preconditioned by a pyamg smoothed-aggregation V-cycle"
    requires_symmetric: ClassVar[bool] = True
    requires_definite: ClassVar[bool] = True
    iterative: ClassVar[bool] = True
    _uses_B: ClassVar[bool] = True

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, rebuild_every: int = 1,
                 rebuild_growth: float = 1.5,
                 strength: str = "symmetric", smoother: str = "block_gauss_seidel",
                 sweep: str = "symmetric", max_coarse: int = 10, cycle: str = "V",
                 hierarchy_drop: float = 0.0, engine: str = "auto") -> None:
        amg_compiled.resolve_engine(engine)
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.engine = engine
        self.hierarchy_drop = _check_drop(hierarchy_drop)
        self.rebuild_every = rebuild_every
        if rebuild_growth < 0:
            raise ValueError(f"rebuild_growth must be >= 0, got {rebuild_growth}")
        self.rebuild_growth = rebuild_growth
        self.strength = strength
        self.smoother = smoother
        self.sweep = _check_sweep(sweep)
        self.max_coarse = max_coarse
        _check_cycle(cycle, self._cycle_accel)
        self.cycle = cycle

    #: the Krylov method the cycle preconditions (None: stand-alone cycles)
    _cycle_accel: ClassVar[str | None] = "cg"

    def _build(self, A: sp.csr_matrix) -> pyamg.multilevel.MultilevelSolver:
        pre, post = _smoothers(self.smoother, self.sweep)
        return pyamg.smoothed_aggregation_solver(
            A, B=self._B(), symmetry="hermitian", strength=self.strength,
            presmoother=pre, postsmoother=post, max_coarse=self.max_coarse,
            coarse_solver=_coarse_solver(A))

    def _run(self, A, b, x0, rtol, maxiter, proj):
        return self._cg(A, b, x0, rtol, maxiter, proj)


class PyAMGSA(PyAMGCG):
    """Smoothed-aggregation AMG (pyamg) used stand-alone: V-cycles, no Krylov acceleration.

    ``rebuild_every`` as for :class:`PyAMGCG`; with a stale hierarchy the cycles are
    applied to the new A as ``x <- x + a M (b - A x)`` with the minimal-residual step
    ``a`` (one V-cycle of the old matrix per iteration).
    """

    description: ClassVar[str] = "pyamg smoothed-aggregation AMG, stand-alone V-cycles"
    _cycle_accel: ClassVar[str | None] = None

    # the constructor, parameters and hierarchy build are PyAMGCG's; only _run differs

    def _run(self, A, b, x0, rtol, maxiter, proj):
        return self._standalone(A, b, x0, rtol, maxiter, proj)


class PyAMGRugeStuben(_AMGSolver):
    """Classical Ruge-Stuben AMG (pyamg) as the preconditioner of a Krylov method.

    ``accel``: ``"cg"`` (default), ``"bicgstab"``, ``"gmres"`` (restart 50) or ``None``
    for stand-alone V-cycles. ``theta`` is the classical strength threshold (in [0, 1),
    default 0.25): a_ij is a strong connection of row i when |a_ij| >= theta max_k!=i |a_ik|.
    On the SPH Laplacian, whose ~20 neighbour weights fall off smoothly with distance,
    0.25 leaves each row a few strong neighbours; a lower threshold (0.05) makes more of
    them strong, so the splitting coarsens faster (operator complexity 1.40 against 1.56
    on the Poisson-disk spin-down) and interpolates from more C points, and the V-cycle's
    iterations from zero grow less with N. ``max_coarse``: the size (rows) below which the
    hierarchy stops, its coarsest level solved by a dense pseudo-inverse (an integer
    >= 1, default 10); 300 takes two to three levels off a large hierarchy
    (docs/performance.md, "Issue 15, session 11").
    ``second_pass`` (default on) runs the second pass of the Ruge-Stuben C/F splitting,
    which makes F points with a strong F-F connection and no common C point into C
    points: on Poisson-disk particles the first pass alone leaves such pairs, whose
    classical interpolation is poor, and the iterations grew with N (from zero: 12 / 14 /
    17 at 4,000 / 16,000 / 64,000 spin-down particles; with the second pass 8 / 8 / 9, at
    an operator complexity of 1.55 against 1.23; docs/performance.md).

    ``build``: how the hierarchy is built. ``"lean"`` (default): pyamg's Ruge-Stuben set-up
    without its copies of the strength matrix (``plugins/amg_setup.py``; the same
    hierarchy to the bit, 0.3 GiB less peak memory at 10^6 spin-down particles);
    ``"pyamg"``: ``pyamg.ruge_stuben_solver`` itself.

    ``engine``: what runs CG and the cycle. ``"numba"``: one compiled call per solve
    (``plugins/amg_compiled.py``: pyamg's Gauss-Seidel sweeps in pyamg's row order, the
    V- or W-cycle, the coarse pseudo-inverse, SciPy's CG recurrences; the same bits as
    the pyamg path, tested), about a quarter less time per CG iteration on the
    spin-down's PPE; ``"pyamg"``: pyamg's smoothers under ``scipy.sparse.linalg.cg``;
    ``"auto"`` (default): numba when it is installed. Where the compiled path does not
    apply (``accel`` gmres, bicgstab or None, the F- and AMLI-cycles) the solver keeps
    pyamg's path and says why in ``engine_fallback``; ``engine_used`` names the path of
    the current hierarchy. With ``numerics.threads`` > 1 the products with the finest
    matrix run in parallel over rows (same bits on any thread count).

    ``smoother``: ``"gauss_seidel"`` (default; ``sweep`` as above) or ``"jacobi"``:
    damped Jacobi with weight ``omega`` (default 0.7, in (0, 1)), one iteration before
    and one after the coarse correction for ``sweep: forward_backward``, two for
    ``symmetric`` (the cycle stays symmetric, as CG needs). Jacobi updates every row from
    the previous iterate, so with threads its sweeps run in parallel over rows, with the
    same bits on any thread count, where Gauss-Seidel is sequential; from x = 0 (every
    level's first visit in a V-cycle) a sweep is a scaling, without a product. Different
    results from Gauss-Seidel's (the solve's tolerance apart); on the spin-down's PPE
    (14,273 rows) the same 6 iterations from the step's guess, 9 against 8 from zero.
    """

    description: ClassVar[str] = "CG preconditioned by a pyamg Ruge-Stuben (classical) V-cycle"
    requires_symmetric: ClassVar[bool] = True
    requires_definite: ClassVar[bool] = True
    iterative: ClassVar[bool] = True

    _ACCELS: ClassVar[tuple[str | None, ...]] = ("cg", "bicgstab", "gmres", None)

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, accel: str | None = "cg",
                 rebuild_every: int = 1,
                 rebuild_growth: float = 1.5, theta: float = 0.25,
                 sweep: str = "symmetric", max_coarse: int = 10, cycle: str = "V",
                 hierarchy_drop: float = 0.0, second_pass: bool = True,
                 engine: str = "auto", smoother: str = "gauss_seidel",
                 omega: float = JACOBI_OMEGA, build: str = "lean") -> None:
        amg_compiled.resolve_engine(engine)
        if build not in RS_BUILDS:
            raise ValueError(f"build {build!r}; accepted: {', '.join(RS_BUILDS)}")
        self.build = build
        if smoother not in RS_SMOOTHERS:
            raise ValueError(f"smoother {smoother!r}; accepted: {', '.join(RS_SMOOTHERS)}")
        self.smoother = smoother
        self.omega = _check_omega(omega)
        if accel not in self._ACCELS:
            raise ValueError(f"accel must be one of {self._ACCELS}, got {accel!r}")
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.accel = accel
        self.hierarchy_drop = _check_drop(hierarchy_drop)
        self.rebuild_every = rebuild_every
        if rebuild_growth < 0:
            raise ValueError(f"rebuild_growth must be >= 0, got {rebuild_growth}")
        self.rebuild_growth = rebuild_growth
        self.theta = _check_theta(theta)
        self.sweep = _check_sweep(sweep)
        self.max_coarse = _check_max_coarse(max_coarse)
        _check_cycle(cycle, accel)
        self.cycle = cycle
        if not isinstance(second_pass, bool):
            raise ValueError(f"second_pass must be true or false, got {second_pass!r}")
        self.second_pass = second_pass
        self.engine = engine

    def _build(self, A: sp.csr_matrix) -> pyamg.multilevel.MultilevelSolver:
        pre, post = _smoothers(self.smoother, self.sweep, self.omega)
        if self.build == "pyamg":
            return pyamg.ruge_stuben_solver(A, strength=("classical", {"theta": self.theta}),
                                            CF=("RS", {"second_pass": self.second_pass}),
                                            presmoother=pre, postsmoother=post,
                                            max_coarse=self.max_coarse,
                                            coarse_solver=_coarse_solver(A))
        # the same hierarchy without pyamg's copies of the strength matrix
        return amg_setup.ruge_stuben_solver(A, theta=self.theta, second_pass=self.second_pass,
                                            presmoother=pre, postsmoother=post,
                                            max_coarse=self.max_coarse,
                                            coarse_solver=_coarse_solver(A))

    def _run(self, A, b, x0, rtol, maxiter, proj):
        if self.accel is None:
            return self._standalone(A, b, x0, rtol, maxiter, proj)
        if self.accel == "cg":
            return self._cg(A, b, x0, rtol, maxiter, proj)
        M = _project_operator(self._M, proj, A.shape[0])
        return _krylov(self.accel, A, b, x0, rtol, maxiter, M)


# --------------------------------------------------------------------------- direct
class Direct(_BaseSolver):
    """Sparse direct solve (SuperLU ``splu``).

    With a null space n the system is grounded: the equation and unknown k where |n| is
    largest are dropped, the remaining matrix (non-singular when null(A) = span(n)) is
    factorised, and the solution is projected orthogonal to n: the exact solution
    orthogonal to n of ``A x = P b`` (row k holds by itself, since n^T A = 0). The diagonal
    of A is never perturbed. ``setup`` already factorises the grounded system when A
    annihilates constants, so a Neumann solve with ``nullspace=ones`` reuses it. A
    factorisation is only reused for the very same matrix (same pattern and values).
    ``refine`` steps of iterative refinement are taken while the residual is above rtol
    (reported as iterations).

    ``symmetric_mode`` (default, for symmetric or nearly symmetric A): minimum-degree
    ordering of A^T + A, SuperLU SymmetricMode and threshold pivoting 0.01. (A bordered
    Lagrange-multiplier system, used before, made SuperLU fill in catastrophically at
    14k unknowns: 149 s per factorisation against a fraction of a second now.)
    ``symmetric_mode=False``: SuperLU defaults (COLAMD, partial pivoting).
    """

    description: ClassVar[str] = "sparse direct LU (SuperLU); grounded system for a null space"
    requires_symmetric: ClassVar[bool] = False
    iterative: ClassVar[bool] = False

    def __init__(self, *, rtol: float = 1e-8, maxiter: int = 500, symmetric_mode: bool = True,
                 refine: int = 2) -> None:
        super().__init__(rtol=rtol, maxiter=maxiter)
        self.symmetric_mode = symmetric_mode
        self.refine = refine
        self._A: sp.csr_matrix | None = None
        self._lu: Any = None
        self._lu_n: np.ndarray | None = None  # unit null vector of the grounded factor
        self._perm: np.ndarray | None = None  # unknowns kept by the grounding
        self._lu_error: str | None = None

    def _splu_kw(self) -> dict[str, Any]:
        if self.symmetric_mode:
            return {"permc_spec": "MMD_AT_PLUS_A", "diag_pivot_thresh": 0.01,
                    "options": {"SymmetricMode": True}}
        return {"permc_spec": "COLAMD"}

    @staticmethod
    def _ordering(A: sp.csr_matrix) -> np.ndarray:
        """A symmetric fill-reducing ordering of A (minimum degree on A^T + A), taken from
        a cheap SuperLU ILU of a shifted copy (only its pattern matters)."""
        n = A.shape[0]
        shift = max(float(np.abs(A.diagonal()).max(initial=0.0)), 1.0)
        B = (abs(A) + shift * sp.identity(n, format="csr")).tocsc()
        ilu = sla.spilu(B, drop_tol=1.0, fill_factor=1, permc_spec="MMD_AT_PLUS_A",
                        diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        return np.argsort(ilu.perm_c)

    def _factor(self, A: sp.csr_matrix, unit: np.ndarray | None) -> None:
        self._lu, self._lu_n, self._perm, self._lu_error = None, unit, None, None
        kw = self._splu_kw()
        try:
            if unit is None:
                self._lu = sla.splu(A.tocsc(), **kw)
                return
            # ground the system: drop the equation and unknown k where the null vector is
            # largest; A without row/column k is non-singular, and row k holds by itself
            # for a consistent right-hand side (n^T A = 0). No diagonal is changed.
            k = int(np.argmax(np.abs(unit)))
            keep = np.ones(A.shape[0], dtype=bool)
            keep[k] = False
            self._perm = np.flatnonzero(keep)
            self._lu = sla.splu(A[keep][:, keep].tocsc(), **kw)
        except RuntimeError as exc:  # exactly singular
            self._lu, self._perm, self._lu_error = None, None, str(exc)

    def _setup(self, A: sp.csr_matrix) -> None:
        self._A = A
        n = A.shape[0]
        ones = np.ones(n)
        scale = float(abs(A).sum(axis=1).max()) if A.nnz else 0.0
        if n > 1 and scale > 0 and float(np.abs(A @ ones).max()) <= 1e-12 * scale:
            self._factor(A, ones / math.sqrt(n))
        else:
            self._factor(A, None)

    def setup_matrix(self) -> sp.csr_matrix | None:
        """The matrix of the current factorisation."""
        return self._A

    def _same_matrix(self, A: sp.csr_matrix) -> bool:
        H = self._A
        if H is None:
            return False
        if H is A:
            return True
        return (H.shape == A.shape and H.nnz == A.nnz and np.array_equal(H.indptr, A.indptr)
                and np.array_equal(H.indices, A.indices) and np.array_equal(H.data, A.data))

    def _prepare(self, A: sp.csr_matrix, proj: _Projector | None) -> None:
        if not self._same_matrix(A):
            self._A = A
            self._factor(A, None if proj is None else proj.unit)
            return
        if proj is not None and (self._lu_n is None or not _same_direction(self._lu_n,
                                                                           proj.unit)):
            self._factor(A, proj.unit)

    def _apply(self, r: np.ndarray) -> np.ndarray:
        n = r.shape[0]
        if self._lu_n is None:
            return self._lu.solve(r)
        x = np.zeros(n)
        x[self._perm] = self._lu.solve(r[self._perm])
        return x - self._lu_n * (self._lu_n @ x)  # the solution orthogonal to the null space

    def _run(self, A, b, x0, rtol, maxiter, proj):
        if self._lu is None:
            return x0, -1, 0
        bnorm = float(np.linalg.norm(b))
        x = self._apply(b)
        steps = 0
        for _ in range(max(0, int(self.refine))):
            r = b - A @ x
            if float(np.linalg.norm(r)) <= rtol * bnorm:
                break
            x = x + self._apply(r)
            steps += 1
        return x, 0, steps


SOLVERS: dict[str, type[Solver]] = {
    "pyamg_cg": PyAMGCG,
    "pyamg_sa": PyAMGSA,
    "pyamg_rs": PyAMGRugeStuben,
    "cg_jacobi": CGJacobi,
    "cg_ilu": CGILU,
    "bicgstab_jacobi": BiCGStabJacobi,
    "bicgstab_ilu": BiCGStabILU,
    "gmres_jacobi": GMRESJacobi,
    "gmres_ilu": GMRESILU,
    "direct": Direct,
}
"""The built-in solvers by registry name (mirrors the entry points in pyproject.toml)."""
