"""Extreme inputs against the core (sphlab.neighbours, sphlab.operators, ISPHStepper with a
tiny SceneSetup): near-coincident particles, a particle without neighbours, particles on
and outside a wall, h/dx at both ends of its range, density jumps up to 1000, dt down to
1e-7, zero viscosity. Each must give a finite, correct answer or a clear error, never a
NaN passed on silently."""

from __future__ import annotations

import numpy as np
import pytest

from sphlab import operators as op
from sphlab.interfaces import SceneSetup, Side
from sphlab.neighbours import SIDES, build_pairs
from sphlab.registry import create, list_plugins
from sphlab.stepper import ISPHStepper, Numerics, State
from sphlab.testing import strategies as S

KERNELS = sorted(list_plugins("kernels"))
LAPLACIANS = sorted(list_plugins("laplacians"))
PATHS = ("fused", "reference")
N = 12  # particles per side of the unit box


def box_setup(x: np.ndarray, dx: float = 1.0 / N, rho: np.ndarray | None = None,
              mu: float = 0.01, gravity: np.ndarray | None = None,
              v: np.ndarray | None = None) -> SceneSetup:
    """Unit box with no-slip walls; the vortex spin-down's rotation unless v is given."""
    n = len(x)
    rho = np.ones(n) if rho is None else rho
    if v is None:
        v = 0.25 * np.column_stack([x[:, 1] - 0.5, 0.5 - x[:, 0]])
    return SceneSetup(x=x, v=v, m=rho * dx * dx, rho=rho, mu=np.full(n, mu),
                      phase=np.zeros(n, dtype=np.int8), bounds=(0.0, 1.0, 0.0, 1.0),
                      sides={s: Side("no_slip") for s in SIDES}, gravity=gravity, dx=dx)


def lattice_x(n: int = N) -> np.ndarray:
    return S.lattice_cloud(n, n, 1.0 / n, "walls").x.copy()


def advance(setup: SceneSetup, steps: int = 1, hdx: float = 1.3, dt: float = 1e-3,
            kernel: str = "cubic_spline", laplacian: str = "cleary_monaghan",
            solver: str = "pyamg_cg", path: str = "fused", boundary: str = "mirror_ghosts"):
    stepper = ISPHStepper(setup, create("kernels", kernel), create("laplacians", laplacian),
                          create("solvers", solver), dt, hdx * setup.dx,
                          Numerics(pair_path=path), boundary=create("boundaries", boundary))
    state = State(x=setup.x.copy(), v=setup.v.copy(), p=None)
    reports = [stepper.step(state) for _ in range(steps)]
    return state, reports


def assert_finite(state: State) -> None:
    for name in ("x", "v", "p"):
        a = getattr(state, name)
        assert np.all(np.isfinite(a)), f"non-finite {name}"


def assert_sound_step(state: State, rep) -> None:
    """Finite state, converged pressure solve, divergence reduced by the projection."""
    assert_finite(state)
    assert rep.solver_converged, (rep.solver_info, rep.solver_residual)
    assert np.isfinite(rep.divergence_after) and np.isfinite(rep.density_error)
    assert rep.divergence_after < rep.divergence_before


# --------------------------------------------------------------------------- near-coincident
@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("eps", [0.0, 1e-12, 1e-9])
def test_near_coincident_pair_geometry(kernel, eps):
    """Two particles eps h apart: W, F = W'/r and grad_W finite; for eps > 0, F is the
    limit W''(0) (to the rounding of W'(r) at small r) and grad_W -> 0 (for eps = 0 the
    pair is skipped: F = 0, grad_W = 0)."""
    k = create("kernels", kernel)
    h = 0.1
    x = np.array([[0.5, 0.5], [0.5 + eps * h, 0.5]])
    pairs = build_pairs(S.open_images(x), k, h)
    assert len(pairs.i) == 2
    for a in (pairs.W, pairs.F, pairs.grad_W):
        assert np.all(np.isfinite(a))
    d2W0 = float(k.d2W_dr2(np.zeros(1), h)[0])
    # dW/dr cancels to O(q) at small q: relative rounding error of F
    # ~ (a few ulp x the largest term of W', ~500 for the quintic) / (|W''(0)| q)
    rtol = max(1e-3, 1e-14 / eps) if eps > 0 else 0.0
    if eps > 0:
        assert np.allclose(pairs.F, d2W0, rtol=rtol)
    else:
        assert np.all(pairs.F == 0)
    assert np.all(np.abs(pairs.grad_W) <= abs(d2W0) * pairs.r[:, None] * (1 + rtol))


@pytest.mark.parametrize("laplacian", LAPLACIANS)
def test_coincident_particles_in_the_laplacian(laplacian):
    x = lattice_x()
    x[1] = x[0]  # exactly coincident
    x[3] = x[2] + [1e-10 / N, 0.0]  # near-coincident
    cloud = S.Cloud(x=x, dx=1.0 / N, boundary="walls", bounds=(0, 1, 0, 1),
                    sides={s: Side("no_slip") for s in SIDES})
    k = create("kernels", "cubic_spline")
    pairs = cloud.pairs(k, 1.3 / N)
    m = np.full(len(pairs.images.x), 1.0 / N**2)
    lap = create("laplacians", laplacian)
    system = lap.assemble(pairs, m, np.ones_like(m))
    assert np.all(np.isfinite(system.L.data))
    if lap.neumann:  # constants in the null space (not exact_projection's: G 1 != 0)
        assert np.abs(system.L @ np.ones(len(x))).max() <= 1e-12 * np.abs(system.L).max()


@pytest.mark.parametrize("path", PATHS)
def test_near_coincident_particles_step(path):
    x = lattice_x()
    x[1] = x[0] + [1e-9 / N, 0.0]
    x[5] = x[4]
    state, (rep,) = advance(box_setup(x), path=path)
    assert_sound_step(state, rep)
    # two particles at one place double the summation density there: reported, not hidden
    assert rep.density_error > 0.3


# --------------------------------------------------------------------------- no neighbours
@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("solver", ["pyamg_cg", "cg_jacobi", "direct"])
def test_particle_without_neighbours(solver, path):
    """A particle with no neighbour (and no wall within its support) has no pressure
    coupling: the solve must still converge, give it p = 0, leave the other particles as
    they would be without it, and move it ballistically."""
    cluster = S.lattice_cloud(6, 6, 1.0 / N, "walls").x.copy()  # lower-left corner
    lone = np.array([[0.75, 0.75]])
    s_all = box_setup(np.vstack([cluster, lone]))
    s_cluster = box_setup(cluster.copy())
    st_all, (rep,) = advance(s_all, solver=solver, path=path)
    st_c, (rep_c,) = advance(s_cluster, solver=solver, path=path)
    assert_finite(st_all)
    assert rep.solver_converged, (rep.solver_info, rep.solver_residual)
    assert abs(st_all.p[-1]) <= 1e-8 * np.abs(st_c.p).max()
    scale = np.abs(st_c.v).max()
    assert np.abs(st_all.v[:-1] - st_c.v).max() <= 1e-6 * scale
    assert np.abs(st_all.p[:-1] - st_c.p).max() <= 1e-6 * np.abs(st_c.p).max()
    assert np.allclose(st_all.v[-1], s_all.v[-1])
    assert np.allclose(st_all.x[-1], s_all.x[-1] + 1e-3 * s_all.v[-1])


# --------------------------------------------------------------------------- walls
@pytest.mark.parametrize("path", PATHS)
def test_particles_on_and_outside_a_wall(path):
    """A particle exactly on the left wall (its ghost coincides with it) and one 0.3 dx
    outside: finite, the crossing is reported and the particles are put back inside."""
    x = lattice_x()
    x[0] = [0.0, 0.5]
    x[1] = [-0.3 / N, 0.3]
    state, (rep,) = advance(box_setup(x), path=path)
    assert_finite(state)
    assert rep.solver_converged
    assert rep.n_reflected >= 1 and rep.max_outside > 0.2
    assert np.all((state.x >= 0.0) & (state.x <= 1.0))


def test_particle_on_the_wall_in_the_laplacian():
    x = lattice_x()
    x[0] = [0.0, 0.5]
    cloud = S.Cloud(x=x, dx=1.0 / N, boundary="walls", bounds=(0, 1, 0, 1),
                    sides={s: Side("no_slip") for s in SIDES})
    k = create("kernels", "cubic_spline")
    pairs = cloud.pairs(k, 1.3 / N)
    own = (pairs.i == 0) & (pairs.src[pairs.j] == 0)
    assert own.any() and np.all(pairs.r[own] == 0)  # its own ghost, at its own place
    for name in LAPLACIANS:
        m = np.full(len(pairs.images.x), 1.0 / N**2)
        lap = create("laplacians", name)
        L = lap.assemble(pairs, m, np.ones_like(m)).L
        assert np.all(np.isfinite(L.data))
        if lap.neumann:  # (exact_projection: constants are not in its null space)
            assert abs((L @ np.ones(len(x)))[0]) <= 1e-12 * abs(L[0, 0])


# --------------------------------------------------------------------------- h/dx range
@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("hdx", [1.0, 2.0])
@pytest.mark.parametrize("kernel", KERNELS)
def test_smoothing_ratio_at_both_ends(kernel, hdx, path):
    state, (rep,) = advance(box_setup(lattice_x()), hdx=hdx, kernel=kernel, path=path)
    assert_sound_step(state, rep)
    assert rep.density_error < 0.05


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("h", [1e-6, 1e6])
def test_kernels_at_extreme_smoothing_lengths(kernel, h):
    """W(r, h) h^2 and dW/dr h^3 depend on r/h only: finite and scale-free at h = 1e-6
    and 1e6."""
    k = create("kernels", kernel)
    q = np.linspace(0.0, k.support * 1.2, 101)
    W1, dW1 = k.W(q, 1.0), k.dW_dr(q, 1.0)
    W, dW = k.W(q * h, h), k.dW_dr(q * h, h)
    assert np.all(np.isfinite(W)) and np.all(np.isfinite(dW))
    assert np.allclose(W * h**2, W1, rtol=1e-12, atol=0)
    assert np.allclose(dW * h**3, dW1, rtol=1e-12, atol=1e-300)


# --------------------------------------------------------------------------- density jumps
def hydrostatic(ratio: float, n: int = 24, g: float = 1.0):
    """Heavy fluid (rho = ratio) below y = 0.5, light (1) above, the hydrostatic pressure
    (dp/dy = -rho g, continuous): (1/rho) grad p = -g is continuous, so
    div((1/rho) grad p) = 0 everywhere."""
    cloud = S.lattice_cloud(n, n, 1.0 / n, "walls")
    y = cloud.x[:, 1]
    rho = np.where(y < 0.5, ratio, 1.0)
    p = np.where(y < 0.5, ratio * g * (0.5 - y), 0.0) + g * (1.0 - np.maximum(y, 0.5))
    return cloud, rho, p


@pytest.mark.parametrize("ratio", [1.0, 2.0, 10.0, 1000.0])
def test_density_jump_hydrostatic_balance_in_the_laplacian(ratio):
    """The chapter's harmonic mean keeps L p_hydrostatic ~ 0 across a jump of up to 1000
    (|L p| <= 0.1 g/h away from the top and bottom walls); the arithmetic mean does not
    (its error grows with the ratio); every Laplacian stays finite."""
    g = 1.0
    cloud, rho, p = hydrostatic(ratio)
    k = create("kernels", "cubic_spline")
    h = 1.3 * cloud.dx
    pairs = cloud.pairs(k, h)
    y = cloud.x[:, 1]
    inner = (y > k.radius(h)) & (y < 1.0 - k.radius(h))
    m = rho * cloud.dx**2
    err = {}
    for name in LAPLACIANS:
        L = create("laplacians", name).assemble(pairs, pairs.images.scalar(m),
                                                pairs.images.scalar(rho)).L
        Lp = L @ p
        assert np.all(np.isfinite(Lp))
        err[name] = float(np.abs(Lp[inner]).max()) / (g / h)
    assert err["cleary_monaghan"] <= 0.1
    if ratio >= 1000:
        assert err["arithmetic_mean"] > 100 * err["cleary_monaghan"]


#: free fall for the three steps of the rest tests: g t = 3e-3 (g = 1, dt = 1e-3)
FREE_FALL = 3e-3
#: "at rest" after three steps: 15% of free fall. Measured with hydrostatic_ghosts (fused
#: and reference alike): 2.3e-5 (one fluid), 8.5e-5 (ratio 2), 2.0e-4 (10), 2.3e-4 (100),
#: 2.4e-4 (1000); with the pressure halved 9.8e-4 to 1.05e-3, without it 3.0e-3 (free
#: fall): the former bound 3e-3 passed both
REST_BOUND = 0.15 * FREE_FALL


def _at_rest(ratio: float, path: str, boundary: str = "hydrostatic_ghosts",
             steps: int = 3) -> float:
    cloud, rho, _ = hydrostatic(ratio, n=16)
    s = box_setup(cloud.x.copy(), dx=cloud.dx, rho=rho, mu=0.0,
                  gravity=np.array([0.0, -1.0]), v=np.zeros((cloud.n, 2)))
    state, reps = advance(s, steps=steps, path=path, boundary=boundary)
    assert_finite(state)
    return float(np.abs(state.v).max())


@pytest.mark.parametrize("path", PATHS)
@pytest.mark.parametrize("ratio", [1.0, 2.0, 10.0])
def test_density_jump_stepper_keeps_a_stratified_fluid_at_rest(ratio, path):
    """Heavy below light under gravity, at rest, walls consistent with the body force
    (hydrostatic_ghosts): three steps leave speeds below 15% of free fall (REST_BOUND:
    a step without pressure, or with half of it, fails)."""
    assert _at_rest(ratio, path) <= REST_BOUND


@pytest.mark.parametrize("path", PATHS)
def test_density_jump_1000_stepper_keeps_a_stratified_fluid_at_rest(path):
    """Ratios 100 and 1000 stay at rest with the default pressure gradient, the pair
    harmonic sum_j V_j 2/(rho_i + rho_j) (p_j - p_i) grad_W consistent with the PPE's
    harmonic density mean; the difference form (1/rho_i) sum_j V_j (p_j - p_i) grad_W is
    not (at ratio 100 it reached 1.4 after 3 steps, at 1000 about 800)."""
    assert _at_rest(100.0, path) <= REST_BOUND
    assert _at_rest(1000.0, path) <= REST_BOUND


def test_chapter_ghosts_do_not_hold_a_fluid_at_rest():
    """The chapter's ghosts (dp/dn = 0, mirror_ghosts' default) cannot hold the fluid up:
    1.7e-3 after three steps, 57% of free fall, at every ratio (the reason the shipped
    two-phase configs need a gravity-consistent wall or the boundary layer)."""
    assert _at_rest(2.0, "fused", boundary="mirror_ghosts") > 0.4 * FREE_FALL


#: the long rest (300 steps of 1e-3, 16^2 particles, mu = 0, hydrostatic_ghosts): max
#: speed at t = 0.3 s measured 4.5e-4 (one fluid), 2.7e-3 (2), 6.9e-3 (10), 8.5e-3 (100),
#: 8.7e-3 (1000), still growing: not at rest (issue 19 item 1)
LONG_REST = {1.0: 4.5e-4, 2.0: 2.7e-3, 10.0: 6.9e-3, 100.0: 8.5e-3, 1000.0: 8.7e-3}


@pytest.mark.xfail(reason="not at rest after 300 steps: max speed 2.7e-3 (ratio 2), 6.9e-3 "
                   "(10), 8.5e-3 (100), 8.7e-3 (1000) > g dt = 1e-3 (issue 19 item 1)",
                   strict=False)
@pytest.mark.parametrize("ratio", [2.0, 10.0, 100.0, 1000.0])
def test_density_jump_stepper_long_rest(ratio):
    """300 steps at rest (hydrostatic_ghosts, no viscosity, no shifting): the speeds stay
    below g dt = 1e-3. Fails at every ratio when written (LONG_REST)."""
    assert _at_rest(ratio, "fused", steps=300) <= 1e-3


# --------------------------------------------------------------------------- dt, viscosity
@pytest.mark.parametrize("path", PATHS)
def test_tiny_time_step(path):
    """dt = 1e-7: finite; the pressure scales like 1/dt and the projected velocity is the
    same as with dt = 1e-4 to O(dt) (the projection removes the same divergence).
    Measured: dt p agrees to 3.4e-4, the velocities to 4.0e-4 of max|v| (bounds 2e-3 and
    1.5e-3; the former 0.1 and 0.05 let a pressure off by 5% pass)."""
    s = box_setup(lattice_x())
    st_small, (rep_small,) = advance(s, dt=1e-7, path=path)
    st_ref, (rep_ref,) = advance(s, dt=1e-4, path=path)
    assert_sound_step(st_small, rep_small)
    ratio = (1e-7 * np.abs(st_small.p).max()) / (1e-4 * np.abs(st_ref.p).max())
    assert abs(ratio - 1.0) <= 2e-3
    assert np.abs(st_small.v - st_ref.v).max() <= 1.5e-3 * np.abs(st_ref.v).max()


@pytest.mark.parametrize("path", PATHS)
def test_zero_viscosity(path):
    """mu = 0 (inviscid): finite, and the same step as a vanishing viscosity."""
    st0, (rep0,) = advance(box_setup(lattice_x(), mu=0.0), path=path)
    st1, _ = advance(box_setup(lattice_x(), mu=1e-12), path=path)
    assert_sound_step(st0, rep0)
    assert np.abs(st0.v - st1.v).max() <= 1e-9


# --------------------------------------------------------------------------- NaN never silent
@pytest.mark.parametrize("path", PATHS)
def test_nan_velocity_is_an_error_not_a_result(path):
    """A NaN velocity makes the predicted positions NaN: the neighbour search refuses
    them (ValueError naming non-finite data) instead of stepping on."""
    s = box_setup(lattice_x())
    s.v[3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        advance(s, path=path)


@pytest.mark.parametrize("solver", sorted(list_plugins("solvers")))
def test_nan_right_hand_side_is_reported_by_every_solver(solver):
    """A NaN in the PPE right-hand side gives a breakdown report (not converged, no
    exception), never a converged-looking solution."""
    from sphlab.testing.checks import poisson_test_system

    sys_ = poisson_test_system("lattice")
    b = sys_.b.copy()
    b[7] = np.nan
    sol = create("solvers", solver)
    sol.setup(sys_.K)
    x, info = sol.solve(sys_.K, b, nullspace=np.ones(len(b)))
    assert not info.converged and info.info != 0


def test_summation_density_and_divergence_of_an_isolated_particle():
    x = np.array([[0.5, 0.5]])
    k = create("kernels", "cubic_spline")
    pairs = build_pairs(S.open_images(x), k, 0.1)
    W0 = float(k.W(np.zeros(1), 0.1)[0])
    assert op.summation_density(pairs, np.ones(1), W0)[0] == W0
    assert op.divergence(pairs, np.ones((1, 2)), np.ones(1))[0] == 0.0
