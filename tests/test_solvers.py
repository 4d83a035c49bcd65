"""Tests of the built-in linear solvers (sphlab_plugins.solvers).

Test systems: the 5-point finite-difference Laplacian on a 40 x 40 grid, once with
Dirichlet boundaries (SPD, pyamg.gallery.poisson) and once with Neumann boundaries
(symmetric positive semi-definite, null space = constants), plus a small non-symmetric
convection-diffusion matrix for the solvers that do not require symmetry.
"""

from __future__ import annotations

import inspect
from importlib.metadata import entry_points

import numpy as np
import pyamg
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from sphlab_plugins import amg_compiled
from sphlab_plugins import solvers as S

from sphlab.interfaces import SolveInfo, Solver

RTOL = 1e-8
GRID = 40

ALL = {
    "pyamg_cg": S.PyAMGCG,
    "pyamg_sa": S.PyAMGSA,
    "pyamg_rs": S.PyAMGRugeStuben,
    "cg_jacobi": S.CGJacobi,
    "cg_ilu": S.CGILU,
    "bicgstab_jacobi": S.BiCGStabJacobi,
    "bicgstab_ilu": S.BiCGStabILU,
    "gmres_jacobi": S.GMRESJacobi,
    "gmres_ilu": S.GMRESILU,
    "direct": S.Direct,
}
ITERATIVE = {k: v for k, v in ALL.items() if v.iterative}
NONSYMMETRIC_OK = {k: v for k, v in ALL.items() if not v.requires_symmetric}


# --------------------------------------------------------------------------- matrices
def neumann_laplacian(nx: int, ny: int) -> sp.csr_matrix:
    """5-point Laplacian (positive sign) with homogeneous Neumann boundaries:
    L = diag(degree) - adjacency, so L @ ones = 0."""

    def path(m: int) -> sp.spmatrix:
        e = np.ones(m - 1)
        return sp.diags([e, e], [-1, 1])

    adj = (sp.kron(sp.identity(ny), path(nx)) + sp.kron(path(ny), sp.identity(nx))).tocsr()
    return (sp.diags(np.asarray(adj.sum(axis=1)).ravel()) - adj).tocsr()


@pytest.fixture(scope="module")
def neumann() -> sp.csr_matrix:
    return neumann_laplacian(GRID, GRID)


@pytest.fixture(scope="module")
def dirichlet() -> sp.csr_matrix:
    return pyamg.gallery.poisson((GRID, GRID), format="csr").astype(np.float64)


@pytest.fixture(scope="module")
def rhs() -> np.ndarray:
    b = np.random.default_rng(42).standard_normal(GRID * GRID) + 0.5
    assert abs(b.mean()) > 0.1  # deliberately NOT in the range of the Neumann matrix
    return b


def project(b: np.ndarray) -> np.ndarray:
    return b - b.mean()


def rel_res(A: sp.spmatrix, x: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(b - A @ x) / np.linalg.norm(b))


def rel_diff_up_to_constant(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.linalg.norm(project(x) - project(y)) / np.linalg.norm(project(y)))


@pytest.fixture(scope="module")
def direct_neumann(neumann, rhs) -> np.ndarray:
    x, info = S.Direct().solve(neumann, rhs, nullspace=np.ones(len(rhs)))
    assert info.converged
    return x


# --------------------------------------------------------------------------- SPD system
@pytest.mark.parametrize("name", list(ALL))
def test_spd_reaches_rtol(name, dirichlet, rhs):
    solver = ALL[name]()
    x, info = solver.solve(dirichlet, rhs, rtol=RTOL)
    assert isinstance(info, SolveInfo)
    assert info.info == 0 and info.converged
    assert info.residual <= RTOL
    # the reported residual is the honest, recomputed one
    assert info.residual == pytest.approx(rel_res(dirichlet, x, rhs), rel=1e-6, abs=1e-15)
    if solver.iterative:
        assert info.iterations > 0
    assert info.setup_seconds >= 0.0 and info.solve_seconds >= 0.0
    x_ref = sla.spsolve(dirichlet.tocsc(), rhs)
    # ||e|| <= cond(A) * rtol * ||x||; cond is about 1e3 here
    assert np.linalg.norm(x - x_ref) / np.linalg.norm(x_ref) < 1e-5


# --------------------------------------------------------------------------- Neumann system
@pytest.mark.parametrize("name", list(ALL))
def test_neumann_reaches_rtol_and_matches_direct(name, neumann, rhs, direct_neumann):
    n = len(rhs)
    solver = ALL[name]()
    x, info = solver.solve(neumann, rhs, rtol=RTOL, nullspace=np.ones(n))
    bp = project(rhs)
    assert info.info == 0 and info.converged
    assert info.residual <= RTOL
    # the residual is relative to the projected right-hand side, and honest
    assert info.residual == pytest.approx(rel_res(neumann, x, bp), rel=1e-6, abs=1e-15)
    assert abs(x.mean()) <= 1e-12 * np.abs(x).max()
    if solver.iterative:
        assert info.iterations > 0
    assert rel_diff_up_to_constant(x, direct_neumann) < 1e-6


@pytest.mark.parametrize("name", ["pyamg_cg", "pyamg_sa", "cg_jacobi", "gmres_ilu", "direct"])
def test_neumann_x0_with_constant_offset(name, neumann, rhs, direct_neumann):
    """x0 is projected: a huge constant offset in x0 must not leak into x."""
    n = len(rhs)
    x0 = 1e6 + 0.01 * np.random.default_rng(1).standard_normal(n)
    x, info = ALL[name]().solve(neumann, rhs, x0=x0, nullspace=np.ones(n))
    assert info.converged
    assert abs(x.mean()) <= 1e-10 * np.abs(x).max()
    assert rel_diff_up_to_constant(x, direct_neumann) < 1e-6


def test_direct_singular_is_exact_and_orthogonal(neumann, rhs):
    n = len(rhs)
    A_before = neumann.copy()
    x, info = S.Direct().solve(neumann, rhs, nullspace=np.ones(n))
    assert info.converged and info.iterations == 0
    assert abs(x.mean()) <= 1e-13 * np.abs(x).max()
    bp = project(rhs)
    assert np.linalg.norm(neumann @ x - bp) <= 1e-12 * np.linalg.norm(bp)
    # the matrix (and its diagonal) is left untouched
    assert (neumann != A_before).nnz == 0


def test_direct_singular_is_minimum_norm_solution():
    """Orthogonal to the null space means the pseudo-inverse (minimum-norm) solution."""
    A = neumann_laplacian(9, 7)
    b = np.random.default_rng(3).standard_normal(A.shape[0]) + 2.0
    x, info = S.Direct().solve(A, b, nullspace=np.ones(A.shape[0]))
    x_pinv = np.linalg.pinv(A.toarray()) @ b
    assert info.converged
    np.testing.assert_allclose(x, x_pinv, rtol=0, atol=1e-11 * np.abs(x_pinv).max())


def test_direct_nonconstant_nullspace():
    """The bordered system works for any null vector n: D L D with D = diag(d) has null
    space D^-1 ones."""
    L = neumann_laplacian(8, 8)
    d = np.linspace(1.0, 2.0, L.shape[0])
    A = (sp.diags(d) @ L @ sp.diags(d)).tocsr()
    nvec = 1.0 / d
    assert np.abs(A @ nvec).max() < 1e-12
    b = np.random.default_rng(5).standard_normal(A.shape[0])
    for solver in (S.Direct(), S.PyAMGCG(), S.CGJacobi()):
        x, info = solver.solve(A, b, nullspace=nvec)
        bp = b - nvec * (nvec @ b) / (nvec @ nvec)
        assert info.converged, type(solver).__name__
        assert abs(nvec @ x) <= 1e-10 * np.linalg.norm(nvec) * np.linalg.norm(x)
        assert rel_res(A, x, bp) <= RTOL


# --------------------------------------------------------------------------- failure paths
def _weak(name: str) -> Solver:
    """A solver of that kind with a preconditioner weak enough that 2 iterations can not
    reach 1e-12 (a default-parameter ILU is almost an exact LU on these small grids)."""
    cls = ALL[name]
    if "drop_tol" in cls.param_defaults():
        return cls(drop_tol=1e-1, fill_factor=1)
    return cls()


@pytest.mark.parametrize("name", list(ITERATIVE))
@pytest.mark.parametrize("system", ["dirichlet", "neumann"])
def test_maxiter_reports_not_converged(name, system, request, rhs):
    A = request.getfixturevalue(system)
    ns = np.ones(len(rhs)) if system == "neumann" else None
    b = rhs if ns is None else project(rhs)
    x, info = _weak(name).solve(A, rhs, rtol=1e-12, maxiter=2, nullspace=ns)
    assert not info.converged
    assert info.info > 0
    assert 0 < info.iterations <= 2
    assert info.residual > 1e-12
    assert info.residual == pytest.approx(rel_res(A, x, b), rel=1e-6)
    assert np.all(np.isfinite(x))


@pytest.mark.parametrize("name", list(ALL))
def test_zero_rhs(name, neumann):
    n = neumann.shape[0]
    for ns in (None, np.ones(n)):
        x, info = ALL[name]().solve(neumann, np.zeros(n), nullspace=ns)
        assert info.info == 0 and info.converged and info.residual == 0.0
        assert np.all(x == 0.0)
    # a constant right-hand side projects to zero on the Neumann system
    x, info = ALL[name]().solve(neumann, np.full(n, 3.0), nullspace=np.ones(n))
    assert info.converged and np.abs(x).max() == 0.0 and info.residual <= 1e-14


# --------------------------------------------------------------------------- non-symmetric
@pytest.mark.parametrize("name", list(NONSYMMETRIC_OK))
def test_nonsymmetric_system(name):
    m = 20
    A = pyamg.gallery.poisson((m, m), format="csr").astype(np.float64)
    # upwind convection in x makes the matrix non-symmetric (still an M-matrix)
    e = np.ones(m)
    Dx = sp.kron(sp.identity(m), sp.diags([e[:-1] * -1.0, e], [-1, 0], shape=(m, m)))
    A = (A + 0.8 * Dx).tocsr()
    assert abs(A - A.T).max() > 0.1
    b = np.random.default_rng(7).standard_normal(m * m)
    x, info = ALL[name]().solve(A, b)
    assert info.converged and info.residual <= RTOL
    assert rel_res(A, x, b) == pytest.approx(info.residual, rel=1e-6, abs=1e-15)


# --------------------------------------------------------------------------- set-up reuse
def test_setup_returns_seconds_and_is_reused(dirichlet, rhs):
    s = S.CGILU()
    t = s.setup(dirichlet)
    assert isinstance(t, float) and t >= 0.0
    pre = s._M
    _, i1 = s.solve(dirichlet, rhs)
    assert s._M is pre  # solve did not redo the set-up
    assert i1.setup_seconds >= t
    _, i2 = s.solve(dirichlet, 2.0 * rhs)
    assert i2.converged and i2.setup_seconds < i1.setup_seconds


@pytest.mark.parametrize("cls", [S.PyAMGCG, S.PyAMGSA, S.PyAMGRugeStuben])
def test_rebuild_every_keeps_hierarchy_for_new_matrix(cls, neumann, rhs):
    n = len(rhs)
    s = cls(rebuild_every=3)
    s.setup(neumann)
    ml = s._ml
    # a different matrix with the same null space: varying edge conductivities
    adj = (sp.diags(neumann.diagonal()) - neumann).tocoo()
    c = np.linspace(1.0, 3.0, n)
    W = sp.csr_matrix((adj.data * (c[adj.row] + c[adj.col]), (adj.row, adj.col)), shape=(n, n))
    A2 = (sp.diags(np.asarray(W.sum(axis=1)).ravel()) - W).tocsr()
    assert np.abs(A2 @ np.ones(n)).max() < 1e-10 and abs(A2 - A2.T).max() == 0
    s.setup(A2)
    assert s._ml is ml  # not rebuilt on the 2nd call
    x, info = s.solve(A2, rhs, nullspace=np.ones(n))
    assert info.converged
    assert rel_res(A2, x, project(rhs)) <= RTOL  # solved the NEW matrix
    s.setup(A2)
    assert s._ml is ml  # 3rd call: still the old one
    s.setup(A2)
    assert s._ml is not ml  # 4th call: rebuilt


def test_rebuild_every_one_rebuilds(dirichlet):
    s = S.PyAMGCG()
    s.setup(dirichlet)
    ml = s._ml
    s.setup(dirichlet)
    assert s._ml is not ml


def test_direct_refactorises_for_a_changed_matrix(dirichlet, rhs):
    s = S.Direct()
    s.solve(dirichlet, rhs)
    A2 = (dirichlet + sp.identity(dirichlet.shape[0])).tocsr()
    x, info = s.solve(A2, rhs)
    assert info.converged and rel_res(A2, x, rhs) <= 1e-12


def test_solver_accepts_sparse_arrays_and_other_formats(dirichlet, rhs):
    for A in (sp.csr_array(dirichlet), dirichlet.tocsc(), dirichlet.tocoo()):
        x, info = S.PyAMGCG().solve(A, rhs)
        assert info.converged and rel_res(dirichlet, x, rhs) <= RTOL


# --------------------------------------------------------------------------- parameters
@pytest.mark.parametrize("name", list(ALL))
def test_get_params_roundtrip_and_metadata(name):
    cls = ALL[name]
    assert issubclass(cls, Solver)
    defaults = cls.param_defaults()
    assert {"rtol", "maxiter"} <= set(defaults)
    assert all(v is not inspect.Parameter.empty for v in defaults.values())
    assert cls().get_params() == defaults
    # keyword-only constructor
    sig = inspect.signature(cls.__init__)
    assert all(p.kind is p.KEYWORD_ONLY for k, p in sig.parameters.items() if k != "self")
    with pytest.raises(TypeError):
        cls(1e-6)
    changed = {"rtol": 1e-6, "maxiter": 77}
    if "restart" in defaults:
        changed["restart"] = 20
    if "drop_tol" in defaults:
        changed.update(drop_tol=1e-3, fill_factor=5)
    if "rebuild_every" in defaults:
        changed["rebuild_every"] = 4
    s = cls(**changed)
    params = s.get_params()
    assert set(params) == set(defaults)
    for k, v in changed.items():
        assert params[k] == v
    assert cls(**params).get_params() == params
    assert name and cls.__name__ in repr(s)
    # metadata
    assert isinstance(cls.description, str) and cls.description and "\n" not in cls.description
    assert cls.iterative is (name != "direct")
    assert cls.requires_symmetric is (name.startswith(("cg", "pyamg")))
    assert getattr(cls, "requires_definite", False) is cls.requires_symmetric


def test_ilu_and_gmres_defaults():
    assert S.GMRESJacobi().restart == 50 and S.GMRESILU().restart == 50
    for cls in (S.CGILU, S.BiCGStabILU, S.GMRESILU):
        p = cls().get_params()
        assert p["drop_tol"] == 1e-4 and p["fill_factor"] == 10
    assert S.PyAMGRugeStuben().accel == "cg"
    with pytest.raises(ValueError):
        S.PyAMGRugeStuben(accel="nope")


@pytest.mark.parametrize("accel", [None, "bicgstab", "gmres"])
def test_ruge_stuben_other_accelerations(accel, neumann, rhs, direct_neumann):
    x, info = S.PyAMGRugeStuben(accel=accel).solve(neumann, rhs, nullspace=np.ones(len(rhs)))
    assert info.converged and info.iterations > 0
    assert rel_diff_up_to_constant(x, direct_neumann) < 1e-6


def test_entry_points_point_at_these_classes():
    eps = {ep.name: ep for ep in entry_points(group="sphlab.solvers")}
    if not eps:
        pytest.skip("sphlab is not installed (no entry-point metadata)")
    assert set(ALL) <= set(eps)
    for name, cls in ALL.items():
        assert eps[name].load() is cls


# --------------------------------------------------------------------------- honesty
def test_false_convergence_claim_is_not_trusted(monkeypatch, dirichlet, rhs):
    """A Krylov routine that claims convergence (info 0) without converging: the driver
    checks the true residual, restarts from the returned x, and never reports a false
    success."""
    real = S._krylov
    calls = []

    def lying_once(method, A, b, x0, rtol, maxiter, M, restart=50):
        calls.append(maxiter)
        if len(calls) == 1:
            x, _, k = real(method, A, b, x0, 1e-2, min(maxiter, 3), M, restart)
            return x, 0, k
        return real(method, A, b, x0, rtol, maxiter, M, restart)

    monkeypatch.setattr(S, "_krylov", lying_once)
    x, info = S.CGJacobi().solve(dirichlet, rhs)
    assert len(calls) >= 2
    assert info.converged and rel_res(dirichlet, x, rhs) <= RTOL
    assert calls[1] == 500 - 3  # the restart only gets the iterations left

    def always_lying(method, A, b, x0, rtol, maxiter, M, restart=50):
        return x0 + 0.0, 0, 1

    monkeypatch.setattr(S, "_krylov", always_lying)
    x, info = S.CGJacobi().solve(dirichlet, rhs)
    assert not info.converged and info.info > 0
    assert info.residual == pytest.approx(1.0)


# ------------------------------------------------------------------ regressions
def test_standalone_sa_converges_on_every_neumann_system_whatever_the_random_start():
    """The Poisson-disk Neumann system coarsens to a 1x1 coarsest level whose entry is
    zero up to rounding; with the default pseudo-inverse its ~1e16 inverse wrecked the
    stand-alone cycles in 3 of 16 random starts (pyamg's spectral-radius estimates)."""
    from sphlab.testing.checks import poisson_test_system

    s = poisson_test_system("poisson_disk")
    n = s.K.shape[0]
    Pb = s.b - s.b.mean()
    state = np.random.get_state()
    try:
        for seed in range(16):
            np.random.seed(seed)
            solver = S.PyAMGSA()
            x, info = solver.solve(s.K, s.b, rtol=RTOL, nullspace=np.ones(n))
            assert solver._ml.levels[-1].A.shape == (1, 1)  # the case of the old failure
            assert info.converged, f"seed {seed}: {info}"
            assert np.linalg.norm(Pb - s.K @ x) <= RTOL * np.linalg.norm(Pb)
    finally:
        np.random.set_state(state)


def test_coarse_solver_keeps_a_regular_coarsest_level_and_drops_a_null_mode():
    A = sp.csr_matrix(np.array([[2.0, -1.0], [-1.0, 2.0]]))
    name, kw = S._coarse_solver(A)
    ml = pyamg.ruge_stuben_solver(pyamg.gallery.poisson((30, 30), format="csr"),
                                  coarse_solver=(name, kw))
    Ac = ml.levels[-1].A
    b = np.arange(1.0, Ac.shape[0] + 1)
    assert np.allclose(Ac @ ml.coarse_solver(Ac, b), b)  # regular: the exact inverse
    Z = sp.csr_matrix(np.array([[3e-16]]))  # a 1x1 "zero up to rounding"
    zero = pyamg.multilevel.coarse_grid_solver(S._coarse_solver(A))
    assert zero(Z, np.array([1.0]))[0] == 0.0


@pytest.mark.parametrize("x0", ["zero", "given"])
@pytest.mark.parametrize("family", ["bicgstab", "gmres"])
def test_krylov_reports_the_iterations_a_rerun_needs(x0, family):
    """A rerun with maxiter = the reported count converges, and with one fewer it does
    not. scipy's bicgstab exits after a converged half step without calling back (the
    count missed that iteration); gmres restarted cycles that a small maxiter cut off
    (maxiter was rounded to whole cycles, and one cycle ended when its residual estimate
    converged though the true residual had not)."""
    rng = np.random.default_rng(3)
    A = (pyamg.gallery.poisson((30, 30), format="csr")
         + sp.diags(rng.uniform(0.0, 0.5, 900))).tocsr()
    b = rng.standard_normal(900)
    start = None if x0 == "zero" else 0.1 * rng.standard_normal(900)
    classes = {"bicgstab": (S.BiCGStabJacobi, S.BiCGStabILU),
               "gmres": (S.GMRESJacobi, S.GMRESILU)}[family]
    for cls in classes:
        x, info = cls(rtol=RTOL).solve(A, b, x0=start)
        assert info.converged and info.iterations > 0
        x2, info2 = cls(rtol=RTOL, maxiter=info.iterations).solve(A, b, x0=start)
        assert info2.converged, (cls.__name__, info.iterations, info2)
        if info.iterations > 1:
            _, info3 = cls(rtol=RTOL, maxiter=info.iterations - 1).solve(A, b, x0=start)
            assert not info3.converged  # and no fewer would do


# --------------------------------------------------------------------------- CG + ILU
@pytest.mark.parametrize("kind", ["lattice", "jittered", "poisson_disk"])
def test_cg_ilu_preconditioner_is_symmetric_positive_definite(kind):
    """CG needs a symmetric positive definite preconditioner: cg_ilu's M^-1, applied to
    the identity, is symmetric to round-off (the plain symmetric-mode L U was off by
    1.3-1.8e-3 on these systems, issue 20 item 5) and positive definite, and CG still
    converges in a few iterations. bicgstab_ilu keeps the plain L U."""
    from sphlab.testing.checks import poisson_test_system

    s = poisson_test_system(kind)
    n = s.K.shape[0]
    for A in (s.K, s.K_spd):
        sol = S.CGILU()
        sol.setup(A)
        Minv = sol._M.matmat(np.eye(n))
        assert np.linalg.norm(Minv - Minv.T) / np.linalg.norm(Minv) <= 1e-13
        assert np.linalg.eigvalsh(0.5 * (Minv + Minv.T)).min() > 0
        x, info = sol.solve(A, s.b, nullspace=np.ones(n) if A is s.K else None)
        assert info.converged and info.iterations <= 8
    plain = S.BiCGStabILU()
    plain.setup(s.K_spd)
    Minv = plain._M.matmat(np.eye(n))
    assert np.linalg.norm(Minv - Minv.T) / np.linalg.norm(Minv) > 1e-4


def test_cg_ilu_refuses_the_pivoting_ilu():
    """symmetric_mode = False is SuperLU's pivoting ILU, which has no symmetric form:
    CG refuses it with a message naming the key and the alternatives."""
    with pytest.raises(ValueError, match="symmetric_mode.*bicgstab_ilu"):
        S.CGILU(symmetric_mode=False)
    S.BiCGStabILU(symmetric_mode=False)  # accepted where symmetry is not needed


def _spin_down_system(n: int):
    """The PPE of the configs' Poisson-disk spin-down after 3 steps: (K, f, null)."""
    from pathlib import Path

    from sphlab import config as C
    from sphlab.simulation import Simulation

    cfg = C.load(Path(__file__).resolve().parents[1] / "configs" / "vortex_spindown.yaml",
                 {"particles.n": n, "time.t_end": 1.0})
    sim = Simulation(cfg)
    systems = []
    orig = sim.solver.solve

    def spy(K, f, x0=None, nullspace=None, **kw):
        systems[:] = [(K.copy(), f.copy(), nullspace)]
        return orig(K, f, x0=x0, nullspace=nullspace, **kw)

    sim.solver.solve = spy
    for _ in range(3):
        sim.stepper.step(sim.state)
    return systems[0]


def test_ruge_stuben_second_pass_on_poisson_disk_particles():
    """The second pass of the C/F splitting (pyamg_rs's default) is what pyamg runs, and
    on a Poisson-disk PPE it needs fewer iterations from zero than the first pass alone
    (at 2,500 particles 12 against 8; at 64,000, 17 against 9: docs/performance.md)."""
    K, f, null = _spin_down_system(2500)
    its, coarse = {}, {}
    for second in (False, True):
        s = S.PyAMGRugeStuben(rtol=1e-8, sweep="forward_backward", second_pass=second)
        x, info = s.solve(K, f, nullspace=null)
        assert info.converged
        its[second], coarse[second] = info.iterations, s._ml.levels[1].A.shape[0]
    assert S.PyAMGRugeStuben().second_pass is True
    assert coarse[True] > coarse[False]  # the second pass adds C points
    assert its[True] <= its[False] - 2, its
    with pytest.raises(ValueError, match="second_pass"):
        S.PyAMGRugeStuben(second_pass="yes")


def test_cycles_and_their_krylov_methods(neumann, rhs, direct_neumann):
    """V, W and F cycles precondition; CG refuses the non-symmetric F-cycle with a message
    naming what takes it; an unknown cycle is refused."""
    for cycle, accel in (("V", "cg"), ("W", "cg"), ("F", "gmres"), ("F", "bicgstab")):
        x, info = S.PyAMGRugeStuben(cycle=cycle, accel=accel).solve(
            neumann, rhs, nullspace=np.ones(neumann.shape[0]))
        assert info.converged, (cycle, accel)
        assert np.linalg.norm(x - direct_neumann) <= 1e-6 * np.linalg.norm(direct_neumann)
    with pytest.raises(ValueError, match="not a symmetric preconditioner.*gmres"):
        S.PyAMGRugeStuben(cycle="F")
    with pytest.raises(ValueError, match="not a symmetric preconditioner"):
        S.PyAMGCG(cycle="F")
    S.PyAMGSA(cycle="F")  # stand-alone cycles: no CG
    # the F-cycle is not symmetric (the V- and W-cycles with symmetric sweeps are)
    ml = pyamg.ruge_stuben_solver(pyamg.gallery.poisson((60, 60), format="csr"),
                                  max_coarse=10)
    x, y = np.random.default_rng(1).standard_normal((2, 3600))
    for cycle, symmetric in (("V", True), ("W", True), ("F", False)):
        M = S._preconditioner(ml, cycle)
        asym = abs(M.matvec(x) @ y - x @ M.matvec(y)) / abs(M.matvec(x) @ x)
        assert (asym <= 1e-12) == symmetric, (cycle, asym)
    with pytest.raises(ValueError, match="cycle must be one of V, W, F, AMLI"):
        S.PyAMGRugeStuben(cycle="X")


def test_ruge_stuben_theta_and_max_coarse_reach_the_hierarchy():
    """``theta`` is the classical strength threshold pyamg builds with, and ``max_coarse``
    where the hierarchy stops (session 11: theta 0.05 with max_coarse 300 keeps the
    V-cycle's iterations from zero within 8-9 from 4,000 to 10^6 Poisson-disk particles):
    the hierarchy is pyamg's own for those arguments, a lower theta coarsens faster, and
    the compiled solve runs it with the same bits as pyamg's path."""
    K, f, null = _spin_down_system(2500)
    A = S._pruned(sp.csr_matrix(K))
    built = {}
    for theta, mc in ((0.25, 10), (0.05, 10), (0.05, 300)):
        s = S.PyAMGRugeStuben(sweep="forward_backward", theta=theta, max_coarse=mc)
        x, info = s.solve(K, f, nullspace=null)
        assert info.converged
        assert s.get_params()["theta"] == theta and s.get_params()["max_coarse"] == mc
        ref = pyamg.ruge_stuben_solver(A, strength=("classical", {"theta": theta}),
                                       CF=("RS", {"second_pass": True}), max_coarse=mc)
        assert [lv.A.shape[0] for lv in s._ml.levels] == [lv.A.shape[0] for lv in ref.levels]
        built[theta, mc] = (s._ml, x, info)
        if amg_compiled.numba is not None:
            assert s.engine_used == "numba" and s.engine_fallback is None
            y, info_p = S.PyAMGRugeStuben(sweep="forward_backward", theta=theta,
                                          max_coarse=mc, engine="pyamg").solve(
                K, f, nullspace=null)
            assert np.array_equal(x, y) and info_p.iterations == info.iterations
    default, low, low300 = (built[k][0] for k in ((0.25, 10), (0.05, 10), (0.05, 300)))
    assert low.operator_complexity() < default.operator_complexity() - 0.05
    assert low.levels[1].A.shape[0] < default.levels[1].A.shape[0]
    assert low.levels[-1].A.shape[0] <= 10 < low300.levels[-1].A.shape[0] <= 300
    assert len(low300.levels) < len(low.levels)
    for bad in (-0.1, 1.0, "0.05", True):
        with pytest.raises(ValueError, match=r"theta .* \[0, 1\)"):
            S.PyAMGRugeStuben(theta=bad)
    for bad in (0, -5, 2.5, True, "300"):
        with pytest.raises(ValueError, match="max_coarse .* integer >= 1"):
            S.PyAMGRugeStuben(max_coarse=bad)
