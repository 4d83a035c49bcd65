"""The compiled AMG-CG (plugins/amg_compiled.py, ``engine: numba`` of pyamg_rs / pyamg_cg)
against pyamg's and SciPy's path: the cycle's output and CG's iterates to the bit on the
PPEs of real runs (a Poisson-disk spin-down with its constant null space, a periodic
Taylor-Green, a free-surface drop without one), the fall-back to pyamg's path where the
compiled one does not apply, and the engine parameter."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pyamg
import pytest
from helpers_ppe import ppe_systems
from pyamg.relaxation import relaxation
from sphlab_plugins import amg_compiled as AC
from sphlab_plugins import solvers as S

pytestmark = pytest.mark.skipif(not AC.available(), reason="numba is not installed")

ROOT = Path(__file__).resolve().parents[1]


_systems = ppe_systems


@pytest.fixture(scope="module")
def spin_down():
    """Poisson-disk spin-down (walls, pure Neumann: constant null space)."""
    return _systems("configs/vortex_spindown.yaml", {"particles.n": 2000}, 4)


@pytest.fixture(scope="module")
def taylor_green():
    """Periodic Taylor-Green at U = 1 (pure Neumann)."""
    return _systems("configs/reference/taylor_green.yaml",
                    {"particles.n": 1600, "time.dt": 2.6e-3}, 4)


@pytest.fixture(scope="module")
def drop():
    """Elliptic drop: a free surface (Dirichlet rows), no null space."""
    return _systems("configs/reference/elliptic_drop.yaml",
                    {"solver.name": "pyamg_rs", "solver.sweep": "forward_backward"}, 4)


KINDS = ("spin_down", "taylor_green", "drop")


def _run(solver, systems):
    """Solve the systems in turn with one solver (its hierarchy reused as in a run)."""
    out = []
    for K, f, x0, null in systems:
        x, info = solver.solve(K, f, x0=x0, nullspace=null)
        out.append((x, info.info, info.iterations, info.residual, solver.n_builds))
    return out


def _same(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        assert np.array_equal(ra[0], rb[0]), np.abs(ra[0] - rb[0]).max()
        assert ra[1:] == rb[1:]


# --------------------------------------------------------------------------- engine
def test_engine_parameter():
    assert S.PyAMGRugeStuben().engine == "auto"
    assert S.PyAMGCG().engine == "auto"
    for cls in (S.PyAMGRugeStuben, S.PyAMGCG):
        with pytest.raises(ValueError, match="engine 'fast'; accepted: auto, pyamg, numba"):
            cls(engine="fast")
        s = cls(engine="pyamg")
        assert s.get_params()["engine"] == "pyamg"
        assert cls(**s.get_params()).get_params() == s.get_params()
    assert AC.resolve_engine("auto") == "numba"


def test_without_numba_the_pyamg_path_runs(monkeypatch, drop):
    """Without numba ``auto`` is pyamg's path, and ``numba`` is refused by name."""
    ref = _run(S.PyAMGRugeStuben(engine="pyamg", sweep="forward_backward"), drop)
    monkeypatch.setattr(AC, "numba", None)
    assert AC.resolve_engine("auto") == "pyamg"
    with pytest.raises(ValueError, match="numba is not installed.*accepted here: auto, pyamg"):
        S.PyAMGRugeStuben(engine="numba")
    s = S.PyAMGRugeStuben(sweep="forward_backward")
    _same(_run(s, drop), ref)
    assert s.engine_used == "pyamg" and s.engine_fallback == "engine 'auto'"


# --------------------------------------------------------------------------- the cycle
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("sweep, cycle", [("forward_backward", "V"), ("symmetric", "V"),
                                          ("forward_backward", "W")])
def test_cycle_is_the_preconditioners_bits(kind, sweep, cycle, request):
    """One cycle from zero equals plugins.solvers._preconditioner's (pyamg's operations)
    to the bit, for Ruge-Stuben and smoothed-aggregation hierarchies."""
    K = request.getfixturevalue(kind)[0][0]
    rng = np.random.default_rng(3)
    for solver in (S.PyAMGRugeStuben(sweep=sweep, cycle=cycle),
                   S.PyAMGCG(sweep=sweep, cycle=cycle)):
        solver.setup(K)
        ml = solver._ml
        assert AC.unsupported(ml, cycle) is None
        M = S._preconditioner(ml, cycle)
        cc = AC.CompiledCycle(ml, cycle)
        for _ in range(3):
            r = rng.standard_normal(K.shape[0])
            assert np.array_equal(cc.apply(r), M.matvec(r))


def test_cycle_with_csc_transfer_operators(spin_down):
    """R and P stored as CSC are applied as SciPy's csc_matvec does."""
    K = spin_down[0][0]
    ml = pyamg.ruge_stuben_solver(K, presmoother=("gauss_seidel", {"sweep": "forward"}),
                                  postsmoother=("gauss_seidel", {"sweep": "backward"}),
                                  max_coarse=10, coarse_solver=S._coarse_solver(K))
    for lvl in ml.levels[:-1]:
        lvl.R, lvl.P = lvl.R.tocsc(), lvl.P.tocsc()
    r = np.random.default_rng(0).standard_normal(K.shape[0])
    assert np.array_equal(AC.CompiledCycle(ml, "V").apply(r),
                          S._preconditioner(ml, "V").matvec(r))


def test_unsupported_hierarchies_are_named(spin_down):
    K = spin_down[0][0]
    ml = pyamg.ruge_stuben_solver(K, max_coarse=10)
    assert AC.unsupported(ml, "F").startswith("cycle 'F'")
    assert AC.unsupported(ml, "AMLI").startswith("cycle 'AMLI'")
    rich = pyamg.ruge_stuben_solver(K, presmoother="richardson", postsmoother="richardson")
    assert "smoother" in AC.unsupported(rich, "V")
    jac = pyamg.ruge_stuben_solver(K, presmoother="jacobi", postsmoother="jacobi")
    assert AC.unsupported(jac, "V") is None  # damped Jacobi on CSR levels runs compiled
    sa = pyamg.smoothed_aggregation_solver(K, presmoother="jacobi", postsmoother="jacobi",
                                           max_coarse=10)
    assert "Jacobi on a bsr level" in AC.unsupported(sa, "V")
    sor = pyamg.ruge_stuben_solver(K, presmoother="sor")
    assert "smoother" in AC.unsupported(sor, "V")
    sor.levels[0].presmoother = functools.partial(relaxation.gauss_seidel, omega=1.2)
    assert "omega" in AC.unsupported(sor, "V")
    lu = pyamg.ruge_stuben_solver(K, max_coarse=10, coarse_solver="splu")
    assert "coarse solver" in AC.unsupported(lu, "V")
    one = pyamg.ruge_stuben_solver(K[:5, :5].tocsr(), max_coarse=10)
    assert AC.unsupported(one, "V") == "a hierarchy of one level"
    with pytest.raises(ValueError, match="does not run this hierarchy"):
        AC.CompiledCycle(ml, "F")


# --------------------------------------------------------------------------- CG
@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("params", [{"sweep": "forward_backward"},  # the configs' solver
                                    {"sweep": "symmetric"},
                                    {"sweep": "forward_backward", "cycle": "W"},
                                    {"sweep": "forward_backward", "hierarchy_drop": 0.1},
                                    {"sweep": "forward_backward", "smoother": "jacobi"},
                                    {"sweep": "symmetric", "smoother": "jacobi",
                                     "omega": 0.6}])
def test_rs_cg_is_scipys_bits(kind, params, request):
    """pyamg_rs with the compiled engine gives SciPy's CG to the bit on a run's systems
    (hierarchy reused across them as in a run): x, info, iterations, residual, builds."""
    systems = request.getfixturevalue(kind)
    ref = S.PyAMGRugeStuben(engine="pyamg", **params)
    new = S.PyAMGRugeStuben(engine="numba", **params)
    out_ref, out_new = _run(ref, systems), _run(new, systems)
    _same(out_new, out_ref)
    assert new.engine_used == "numba" and new.engine_fallback is None
    assert ref.engine_used == "pyamg"
    assert all(r[1] == 0 for r in out_new)


@pytest.mark.parametrize("kind", ["spin_down", "drop"])
def test_sa_cg_is_scipys_bits(kind, request):
    """pyamg_cg (smoothed aggregation: BSR levels of 1 x 1 blocks, pyamg's
    bsr_gauss_seidel) alike; its hierarchy draws random vectors, so both start from
    the same random state."""
    systems = request.getfixturevalue(kind)
    out = {}
    for engine in ("pyamg", "numba"):
        np.random.seed(7)
        s = S.PyAMGCG(engine=engine)
        out[engine] = _run(s, systems)
        assert s.engine_used == engine
    _same(out["numba"], out["pyamg"])


def test_contract_edges_match(spin_down, drop):
    """Iteration limits (info > 0), the refinement rounds of a very small rtol, x0 = None,
    a zero x0 and a zero right-hand side go as on the SciPy path."""
    for systems in (spin_down, drop):
        K, f, x0, ns = systems[-1]
        for kw in ({"maxiter": 2}, {"rtol": 1e-15, "maxiter": 60}, {"x0": None},
                   {"x0": np.zeros_like(f)}, {"b": np.zeros_like(f)}):
            res = []
            for engine in ("pyamg", "numba"):
                s = S.PyAMGRugeStuben(engine=engine, sweep="forward_backward")
                s.setup(systems[0][0])
                args = dict(x0=kw.get("x0", x0), nullspace=ns)
                if "rtol" in kw:
                    args["rtol"] = kw["rtol"]
                if "maxiter" in kw:
                    args["maxiter"] = kw["maxiter"]
                x, info = s.solve(K, kw.get("b", f), **args)
                res.append((x, info.info, info.iterations, info.residual))
            assert np.array_equal(res[0][0], res[1][0]), kw
            assert res[0][1:] == res[1][1:], (kw, res[0][1:], res[1][1:])
            if "maxiter" in kw and kw["maxiter"] == 2:
                assert res[1][1] == 2  # not converged: the iterations done


@pytest.mark.parametrize("smoother", ["gauss_seidel", "jacobi"])
def test_threads_give_the_same_bits(monkeypatch, spin_down, smoother):
    """The parallel products, transfers and Jacobi sweeps (numerics.threads > 1, every
    level parallel here) change no bit."""
    from sphlab import pairloops

    if AC.numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("numba may use one thread here (NUMBA_NUM_THREADS)")
    monkeypatch.setattr(AC, "PARALLEL_MIN_ROWS", 0)
    before = pairloops.threads()
    out = {}
    try:
        for t in (1, 2):
            pairloops.set_threads(t)
            s = S.PyAMGRugeStuben(sweep="forward_backward", smoother=smoother)
            out[t] = _run(s, spin_down)
            assert s.engine_used == "numba"
            assert s._compiled.parallel_levels(t).all() == (t > 1)
    finally:
        pairloops.set_threads(before)
    _same(out[2], out[1])
    if smoother == "jacobi":  # and the same as pyamg's own Jacobi sweeps
        _same(out[1], _run(S.PyAMGRugeStuben(sweep="forward_backward", smoother=smoother,
                                             engine="pyamg"), spin_down))


def test_jacobi_sweeps_are_pyamgs_bits(spin_down, drop):
    """The compiled damped-Jacobi sweep (from zero and from a guess, with sorted and with
    unsorted columns) equals pyamg's ``relaxation.jacobi`` to the bit."""
    for K in (spin_down[0][0], drop[0][0]):
        rng = np.random.default_rng(5)
        b, x0 = rng.standard_normal(K.shape[0]), rng.standard_normal(K.shape[0])
        shuffled = K.copy()
        for i in range(shuffled.shape[0]):  # reverse each row's entries
            a, e = shuffled.indptr[i], shuffled.indptr[i + 1]
            shuffled.indices[a:e] = shuffled.indices[a:e][::-1].copy()
            shuffled.data[a:e] = shuffled.data[a:e][::-1].copy()
        shuffled.has_sorted_indices = False
        for M in (K, shuffled):
            ptr, idx = AC._unsigned(M.indptr), AC._unsigned(M.indices)
            low, high = AC._diagonal_positions(ptr, idx)
            assert (low.shape[0] == M.shape[0]) == (M is K)
            for start in (np.zeros_like(x0), x0):
                ref = start.copy()
                relaxation.jacobi(M, ref, b, iterations=1, omega=0.7)
                for kernel in (AC._jacobi, AC._jacobi_par):
                    x = start.copy()
                    kernel(ptr, idx, M.data, x, b, np.empty_like(x), 0.7, not start.any(),
                           low, high)
                    assert np.array_equal(x, ref)


def test_smoother_parameters_are_checked():
    with pytest.raises(ValueError, match="smoother 'sor'; accepted: gauss_seidel, jacobi"):
        S.PyAMGRugeStuben(smoother="sor")
    for omega in (0.0, 1.0, -0.5, 1.5):
        with pytest.raises(ValueError, match="omega must be in \\(0, 1\\)"):
            S.PyAMGRugeStuben(smoother="jacobi", omega=omega)
    s = S.PyAMGRugeStuben(smoother="jacobi", omega=0.6)
    assert s.get_params()["smoother"] == "jacobi" and s.get_params()["omega"] == 0.6


@pytest.mark.parametrize("params", [{"accel": "gmres"}, {"accel": "bicgstab"},
                                    {"accel": None}, {"cycle": "F", "accel": "gmres"}])
def test_what_the_compiled_path_does_not_run_falls_back(params, spin_down):
    """GMRES, BiCGStab, stand-alone cycles and the F-cycle keep pyamg's path (the
    reason in ``engine_fallback``) with the pyamg engine's results."""
    s = S.PyAMGRugeStuben(engine="numba", sweep="forward_backward", **params)
    out = _run(s, spin_down[:2])
    assert s.engine_used == "pyamg" and s.engine_fallback
    _same(out, _run(S.PyAMGRugeStuben(engine="pyamg", sweep="forward_backward", **params),
                    spin_down[:2]))


def test_small_system_of_one_level_falls_back():
    A = S.sp.diags([-np.ones(4), 2.0 * np.ones(5), -np.ones(4)], [-1, 0, 1], format="csr")
    b = np.arange(5.0)
    s = S.PyAMGRugeStuben(engine="numba")
    x, info = s.solve(A, b)
    assert info.converged and s.engine_used == "pyamg"
    assert s.engine_fallback == "a hierarchy of one level"


def test_a_run_is_the_same_with_either_engine():
    """A short spin-down through the config: the same state to the bit."""
    from sphlab import config as C
    from sphlab.simulation import Simulation

    states = {}
    for engine in ("pyamg", "numba"):
        cfg = C.load(ROOT / "configs/vortex_spindown.yaml",
                     {"particles.n": 1200, "time.t_end": 1.0, "solver.engine": engine})
        sim = Simulation(cfg)
        for _ in range(6):
            sim.stepper.step(sim.state)
        states[engine] = (sim.state.x.copy(), sim.state.v.copy(), sim.state.p.copy())
        assert sim.solver.engine_used == engine
    for a, b in zip(states["pyamg"], states["numba"], strict=True):
        assert np.array_equal(a, b)


def test_int64_indices(drop):
    """A matrix with 64-bit indices (and a hierarchy whose levels mix index widths) runs
    compiled with the same bits."""
    systems = []
    for K, f, x0, null in drop[:2]:
        K = K.copy()
        K.indices = K.indices.astype(np.int64)
        K.indptr = K.indptr.astype(np.int64)
        systems.append((K, f, x0, null))
    ref = _run(S.PyAMGRugeStuben(engine="pyamg", sweep="forward_backward"), systems)
    s = S.PyAMGRugeStuben(engine="numba", sweep="forward_backward")
    _same(_run(s, systems), ref)
    assert s.engine_used == "numba"


def test_a_false_convergence_claim_of_the_compiled_cg_is_not_trusted(monkeypatch, spin_down):
    """The solver's driver checks the compiled CG's answer as it checks SciPy's: a claim of
    convergence (info 0) with the true residual above rtol is restarted from that x with
    the iterations left."""
    real = AC.CompiledCycle.cg
    calls, done = [], []

    def lying_once(self, A, b, x0, rtol, maxiter, unit=None, threads=1):
        calls.append(maxiter)
        if len(calls) == 1:
            x, _, k = real(self, A, b, x0, 1e-2, min(maxiter, 2), unit, threads)
            done.append(k)
            return x, 0, k
        return real(self, A, b, x0, rtol, maxiter, unit, threads)

    monkeypatch.setattr(AC.CompiledCycle, "cg", lying_once)
    K, f, x0, null = spin_down[-1]
    s = S.PyAMGRugeStuben(sweep="forward_backward")
    x, info = s.solve(K, f, x0=x0, nullspace=null)
    assert s.engine_used == "numba"
    assert len(calls) >= 2 and calls[1] == 500 - done[0]  # the iterations left
    assert info.converged and info.iterations > done[0]
