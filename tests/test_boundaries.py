"""Wall treatments (issue 13) and the wall defects of the numerics review (issue 20).

Each test names the defect it guards against and fails on it: the chapter's ghost (normal
velocity = the wall's) lets half of a flux through the wall; dp/dn = 0 ghosts give half
the hydrostatic pressure; a particle mirrored back across a wall kept its velocity into
it; the boundary layer freezes a slab; the legacy ghosts must still be reproducible bit
for bit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from sphlab import config, registry
from sphlab.interfaces import SceneSetup, Side
from sphlab.neighbours import make_images
from sphlab.placement import lattice
from sphlab.shifting import tangential_to_interface
from sphlab.simulation import Simulation
from sphlab.stepper import ISPHStepper, Numerics, State
from sphlab.testing.boundary_checks import _no_penetration

ROOT = Path(__file__).resolve().parents[1]
WALLS = {s: Side("no_slip") for s in ("left", "right", "bottom", "top")}


def _boundary(name: str = "hydrostatic_ghosts", **kw):
    return registry.create("boundaries", name, **kw)


def _box(nside: int = 20, rho=None, gravity=(0.0, -1.0), v=None, sides=None):
    bounds = (0.0, 1.0, 0.0, 1.0)
    x = lattice(nside * nside, bounds)
    n, dx = len(x), 1.0 / nside
    rho = np.ones(n) if rho is None else rho(x)
    return SceneSetup(x=x, v=np.zeros_like(x) if v is None else v(x), m=rho * dx * dx,
                      rho=rho, mu=np.full(n, 0.01), phase=(rho > rho.min()).astype(np.int8),
                      bounds=bounds, sides=dict(WALLS if sides is None else sides),
                      gravity=None if gravity is None else np.asarray(gravity, float), dx=dx)


def _stepper(setup, boundary, solver="direct", dt=2e-3, **num) -> ISPHStepper:
    return ISPHStepper(setup, registry.create("kernels", "cubic_spline"),
                       registry.create("laplacians", "cleary_monaghan"),
                       registry.create("solvers", solver), dt=dt, h=1.3 * setup.dx,
                       numerics=Numerics(warm_start=0, **num), boundary=boundary)


def _state(setup) -> State:
    return State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n))


# --------------------------------------------------------------------------- registry
def test_boundary_plugins_are_registered_with_their_parameters():
    plugins = registry.list_plugins("boundaries")
    assert {"mirror_ghosts", "hydrostatic_ghosts"} <= set(plugins)
    b = _boundary("mirror_ghosts", tangential="wall", normal="wall")
    assert b.get_params() == {"tangential": "wall", "normal": "wall", "pressure": "neumann"}
    assert not b.gravity_consistent and _boundary().gravity_consistent
    with pytest.raises(ValueError, match="accepted: neumann, hydrostatic"):
        _boundary("mirror_ghosts", pressure="dirichlet")


def test_run_records_the_boundary_and_its_parameters(tmp_path):
    cfg = config.load(ROOT / "configs" / "vortex_spindown.yaml", quick=True, overrides={
        "particles.n": 100, "time.t_end": 0.01, "time.dt": 0.005,
        "boundary.name": "mirror_ghosts", "boundary.tangential": "wall"})
    sim = Simulation(cfg)
    sim.run(progress=False)
    ds = sim.dataset()
    assert ds.attrs["boundary"] == "mirror_ghosts"
    assert ds.attrs["boundary_tangential"] == "wall"
    assert ds.attrs["boundary_normal"] == "antisymmetric"
    assert ds["n_reflected"].attrs["units"] == "1" and ds["n_reflected"].dims == ("time",)


def test_ghost_velocity_key_moved_with_a_clear_error():
    with pytest.raises(config.ConfigError, match="boundary: {name: mirror_ghosts"):
        config.load(ROOT / "configs" / "vortex_spindown.yaml",
                    overrides={"numerics.ghost_velocity": "mirror"})


# --------------------------------------------------------------------------- item 1
def test_no_slip_ghosts_carry_no_flux_through_the_wall():
    """Review item 1: for v = (0, -1) towards the bottom wall, the volume integral of the
    divergence over the lower half is the flux -U L through its top; the chapter's ghost
    (normal velocity = the wall's) gave -0.49 (half the flux passes the wall)."""
    for items in (_no_penetration(_boundary("mirror_ghosts")),
                  _no_penetration(_boundary("hydrostatic_ghosts", tangential="wall"))):
        assert all(it.passed for it in items), items
    assert _no_penetration(_boundary())[-1].value < 0.02  # 0.0105 at 16^2 and 32^2
    chapter = _no_penetration(_boundary("mirror_ghosts", tangential="wall", normal="wall"))
    assert all(0.45 < it.value < 0.55 for it in chapter)  # the documented defect


def test_image_velocities_normal_antisymmetric_tangential_as_chosen():
    s = _box(8, sides={**WALLS, "top": Side("no_slip", 0.7)})
    rng = np.random.default_rng(0)
    v = rng.normal(size=s.x.shape)
    for tangential in ("wall", "mirror"):
        im = make_images(s.x, s.bounds, s.sides, 0.3, tangential=tangential)
        vel, src, n = im.velocity(v), im.src, im.n_fluid
        top = n + np.flatnonzero(im.x[n:, 1] > 1.0)
        top = top[(im.x[top, 0] > 0) & (im.x[top, 0] < 1)]  # not the corners
        assert np.allclose(vel[top, 1], -v[src[top], 1])
        expect = 0.7 if tangential == "wall" else 1.4 - v[src[top], 0]
        assert np.allclose(vel[top, 0], expect)


# --------------------------------------------------------------------------- hydrostatics
def _first_pressure_error(boundary) -> float:
    s = _box(20)
    st = _stepper(s, boundary)
    state = _state(s)
    st.step(state)
    p_ex = 1.0 - s.x[:, 1]
    return float(np.sqrt(np.mean((state.p - state.p.mean() - p_ex + p_ex.mean()) ** 2)))


def test_first_pressure_solve_under_gravity_is_hydrostatic():
    """The first solve under gravity (20^2, relative to rho g H): gravity-consistent
    ghosts give the hydrostatic pressure to round-off (2e-14 measured); dp/dn = 0 ghosts
    with the antisymmetric normal 0.015; the chapter's ghosts 0.148 (half the pressure)."""
    assert _first_pressure_error(_boundary("hydrostatic_ghosts")) < 1e-10
    assert 0.01 < _first_pressure_error(_boundary("mirror_ghosts")) < 0.02
    assert _first_pressure_error(_boundary("mirror_ghosts", tangential="wall",
                                           normal="wall")) > 0.1


def test_image_pressure_offset_is_hydrostatic_and_zero_for_periodic_copies():
    s = _box(10, sides={"left": Side("periodic"), "right": Side("periodic"),
                        "bottom": Side("no_slip"), "top": Side("free_slip")})
    b = _boundary()
    rho = np.linspace(1.0, 3.0, s.n)
    im = b.images(s.x, s.bounds, s.sides, 0.25)
    c = b.pressure_offset(im, s.x, rho, np.array([0.3, -2.0]))
    n = im.n_fluid
    src = im.src[n:]
    d_y = im.x[n:, 1] - s.x[src, 1]
    assert np.allclose(c, rho[src] * -2.0 * d_y)  # the periodic shift in x adds nothing
    periodic = np.isclose(d_y, 0.0)
    assert periodic.any() and np.all(c[periodic] == 0.0)
    assert b.pressure_offset(im, s.x, rho, None) is None
    assert _boundary("mirror_ghosts").pressure_offset(im, s.x, rho, np.array([0, -1.0])) \
        is None


@pytest.mark.parametrize("ratio, bound", [(1.0, 4.5e-4), (2.0, 2.4e-3), (1000.0, 8e-3)])
def test_fluid_at_rest_stays_at_rest_under_gravity(ratio, bound):
    """50 steps at rest, heavy fluid below (16^2, g = 1, dt = 2e-3, free fall would reach
    0.1): measured max speed 2.2e-4 / 1.2e-3 / 4.1e-3 for one fluid / ratio 2 / ratio
    1000 (the lattice's gradient error and, with two fluids, the interface; not the
    walls). dp/dn = 0 ghosts reach 0.020 / 0.023 / 0.026 (the fluid falls off the top
    wall)."""
    s = _box(16, rho=lambda x: np.where(x[:, 1] < 0.5, ratio, 1.0))
    st, state = _stepper(s, _boundary()), _state(s)
    for _ in range(50):
        st.step(state)
    speed = float(np.sqrt(np.max(np.einsum("ij,ij->i", state.v, state.v))))
    assert speed < bound


# --------------------------------------------------------------------------- item 4
def test_particle_mirrored_back_across_a_wall_reverses_its_normal_velocity():
    s = _box(8, gravity=None)
    st = _stepper(s, _boundary())
    x = s.x.copy()
    v = np.zeros_like(x)
    x[0] = [0.3, -0.01]  # crossed the bottom wall
    v[0] = [0.2, -0.5]
    x[1] = [1.02, 0.4]  # crossed the right wall
    v[1] = [0.4, 0.1]
    x2, v2, count, depth = st.reflect_into_box(x, v)
    assert count == 2 and np.isclose(depth, 0.02 / s.dx)
    assert np.allclose(x2[0], [0.3, 0.01]) and np.allclose(v2[0], [0.2, 0.5])
    assert np.allclose(x2[1], [0.98, 0.4]) and np.allclose(v2[1], [-0.4, 0.1])
    assert np.array_equal(v2[2:], v[2:])


# --------------------------------------------------------------------------- item 2
def test_boundary_layer_freezes_the_wall_slab_and_no_shipped_config_uses_it():
    """The chapter's boundary layer (2 dx) keeps the fluid next to the walls at the wall
    velocity whatever the viscosity (measured: mean speed within 1 dx of the wall 1e-4
    after 100 spin-down steps against 0.117 without it); no shipped configuration uses
    it but the long-wave Rayleigh-Taylor run, which blows up at t = 2.9 s without it
    (session 7, docs/two_phase.md)."""
    over = {"particles.n": 400, "scene.placement": "lattice", "time.t_end": 0.1,
            "time.dt": 0.005}
    near = {}
    for layer in (0.0, 2.0):
        cfg = config.load(ROOT / "configs" / "vortex_spindown.yaml",
                          overrides={**over, "numerics.boundary_layer": layer})
        sim = Simulation(cfg)
        for _ in range(20):
            sim.stepper.step(sim.state)
        x, v = sim.state.x, sim.state.v
        d = np.minimum.reduce([x[:, 0], 1 - x[:, 0], x[:, 1], 1 - x[:, 1]])
        near[layer] = float(np.mean(np.hypot(*v[d < sim.setup.dx].T)))
    assert near[0.0] > 0.05 and near[2.0] < 0.05 * near[0.0]
    for path in sorted((ROOT / "configs").rglob("*.yaml")):
        data = yaml.safe_load(path.read_text())
        layer = (data.get("numerics") or {}).get("boundary_layer", 0.0) \
            if isinstance(data, dict) else 0.0
        if path.name == "rayleigh_taylor_long_wave.yaml":
            assert layer == 2.0
            continue
        assert not layer, f"{path.relative_to(ROOT)} uses the boundary layer"


# --------------------------------------------------------------------------- item 7
def test_default_pressure_gradients_ignore_the_pressure_constant():
    """The difference and harmonic forms see only pressure differences; the symmetric
    (momentum-conserving) form depends on the constant wherever sum_j m_j grad W != 0:
    next to walls and in disorder (documented in docs/boundaries.md)."""
    s = _box(12, rho=lambda x: np.where(x[:, 1] < 0.5, 2.0, 1.0))
    rng = np.random.default_rng(1)
    p = rng.normal(size=s.n)
    for form in ("harmonic", "difference", "symmetric"):
        st = _stepper(s, _boundary(), pressure_gradient=form)
        pairs = st.pairs(s.x)
        a0 = st.pressure_acceleration(pairs, p)
        a1 = st.pressure_acceleration(pairs, p + 1000.0)
        change = float(np.max(np.abs(a1 - a0)) / np.max(np.abs(a0)))
        if form == "symmetric":
            assert change > 1.0  # the constant matters next to the walls
        else:
            assert change < 1e-9


# --------------------------------------------------------------------------- item 3
def test_interface_tangential_shift_removes_the_normal_component():
    rng = np.random.default_rng(2)
    dr = rng.normal(size=(50, 2))
    grad_c = np.zeros((50, 2))
    grad_c[:20] = rng.normal(size=(20, 2)) * 10.0  # interface particles
    out = tangential_to_interface(dr, grad_c, h=0.1)
    n = grad_c[:20] / np.linalg.norm(grad_c[:20], axis=1)[:, None]
    assert np.allclose(np.einsum("ij,ij->i", out[:20], n), 0.0)
    assert np.array_equal(out[20:], dr[20:])


# --------------------------------------------------------------------------- legacy
def test_chapter_ghosts_reproduce_the_previous_results_to_round_off():
    """``mirror_ghosts {tangential: wall, normal: wall}`` is the wall treatment sphlab had
    before the boundary plugins: a lattice spin-down (50 steps) and the stratified tank
    with the chapter's boundary layer (50 steps) equal the states stored from the code of
    commit 1adc3d2 (tests/data/legacy_ghosts.npz)."""
    ref = np.load(ROOT / "tests" / "data" / "legacy_ghosts.npz")
    common = {"numerics.pair_backend": "numpy", "solver.rtol": 1e-12,
              "boundary.name": "mirror_ghosts", "boundary.tangential": "wall",
              "boundary.normal": "wall", "numerics.viscosity_eta": 0.01}
    cases = {"spindown": ("vortex_spindown.yaml", {
        "particles.n": 400, "time.t_end": 0.1, "time.dt": 0.002,
        "scene.placement": "lattice"}),
        "stratified": ("stratified_tank.yaml", {
            "particles.n": 500, "time.t_end": 0.05, "numerics.boundary_layer": 2.0,
            "numerics.interface_density": "mean", "numerics.gradient_correction": "none",
            "checks.density_error_max": 1.5})}
    for name, (path, over) in cases.items():
        cfg = config.load(ROOT / "configs" / path, overrides={**common, **over})
        sim = Simulation(cfg)
        for _ in range(int(round(cfg.time.t_end / cfg.time.dt))):
            sim.stepper.step(sim.state)
        # to round-off: the stored states agree bit for bit on the machine that wrote
        # them; another CPU / library build differs in the last bits (1e-16 in x, v)
        for k in ("x", "v", "p"):
            q, q_ref = getattr(sim.state, k), ref[f"{name}_{k}"]
            scale = max(float(np.abs(q_ref).max()), 1.0)
            assert np.abs(q - q_ref).max() <= 1e-12 * scale, (name, k)


def test_divergence_weights_on_a_linear_field():
    """Issue 19 item 6, the ``mass`` weight beyond code-path equivalence: for v = (x, y)
    (div v = 2) in a fluid of density 3, the consistent ``volume`` weight m_j / rho_j gives
    2 in the interior (the kernel's moment error aside) and the chapter's literal ``mass``
    weight m_j gives rho times that: the two agree only for rho = 1."""
    rho0 = 3.0
    s = _box(20, rho=lambda x: np.full(len(x), rho0), gravity=None,
             v=lambda x: x - 0.5)
    interior = np.all((s.x > 0.2) & (s.x < 0.8), axis=1)
    div = {}
    for weight in ("volume", "mass"):
        st = _stepper(s, _boundary(), divergence_weight=weight)
        div[weight] = st.divergence(st.pairs(s.x), s.v)[interior]
    assert np.allclose(div["volume"], 2.0, rtol=2e-2)
    assert np.allclose(div["mass"], rho0 * div["volume"], rtol=1e-12)


@pytest.mark.parametrize("solver", ["pyamg_rs", "cg_jacobi"])
def test_a_detached_group_of_particles_does_not_break_the_solve(solver):
    """Two particles cut off from the rest (a gap wider than the kernel support, as at a
    violent end-wall impact of the coarse tilted tank): a second null vector makes the
    projected system inconsistent and the solve failed (500 iterations, residual 1e3,
    then a blow-up); the group is pinned (p = 0) and the solve converges."""
    bounds = (0.0, 1.0, 0.0, 1.0)
    x = np.concatenate([lattice(100, (0.0, 0.5, 0.0, 0.5)), [[0.9, 0.9], [0.93, 0.9]]])
    n, dx = len(x), 0.05
    v = np.zeros_like(x)
    v[:, 1] = np.where(x[:, 1] < 0.25, 0.1, -0.1)  # a divergent field in the bulk
    v[-2:] = [[0.2, 0.0], [-0.2, 0.0]]  # and in the detached pair
    s = SceneSetup(x=x, v=v, m=np.full(n, dx * dx), rho=np.ones(n), mu=np.full(n, 0.01),
                   phase=np.zeros(n, np.int8), bounds=bounds, sides=dict(WALLS),
                   gravity=np.array([0.0, -1.0]), dx=dx)
    st = _stepper(s, _boundary(), solver=solver)
    state = _state(s)
    rep = st.step(state)
    assert rep.solver_converged and np.all(np.isfinite(state.v))
    assert rep.extra.get("detached_particles") == 2
    assert np.all(state.p[-2:] == 0.0)
