"""Free surfaces (issue 14): open sides and particle removal, the two detection criteria on
known geometries, the Dirichlet PPE (every solver, both step paths), hydrostatic pressure
under a free surface, probes, and the configuration errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import yaml

from sphlab import config as C
from sphlab import free_surface as fs
from sphlab import registry
from sphlab.interfaces import SceneSetup, Side
from sphlab.neighbours import build_pairs, make_images
from sphlab.probes import interpolate
from sphlab.stepper import ISPHStepper, Numerics, State

SIDES = ("left", "right", "bottom", "top")


def _block(n_side: int = 20, kinds=("no_slip", "open", "no_slip", "open")):
    """A lattice block [0, 1]^2 of n_side^2 particles in the box [0, 2]^2 whose sides are
    ``kinds``: with open right and top the block has a free surface on those two sides."""
    dx = 1.0 / n_side
    xs = (np.arange(n_side) + 0.5) * dx
    X, Y = np.meshgrid(xs, xs)
    x = np.column_stack([X.ravel(), Y.ravel()])
    sides = {s: Side(k) for s, k in zip(SIDES, kinds, strict=True)}
    return x, dx, sides


def _detect(x, dx, sides, bounds, kernel="cubic_spline", detection="divergence"):
    k = registry.create("kernels", kernel)
    h = 1.3 * dx
    pairs = build_pairs(make_images(x, bounds, sides, k.radius(h)), k, h)
    V = np.full(len(x), dx * dx)
    W0 = float(k.W(np.zeros(1), h)[0])
    M_xx, M_xy, M_yy, S, grad_S = fs.moments_pairs(pairs, pairs.images.scalar(V), W0)
    spec = fs.FreeSurface(detection=detection)
    covered = None
    if spec.use_scan:  # Marrone's scan region (the eigenvalue criterion's default)
        covered = fs.scan_covered(fs.renormalised_normal(M_xx, M_xy, M_yy, grad_S), h,
                                  pairs=pairs)
    mask, _ = fs.classify(spec, M_xx, M_xy, M_yy, S, covered)
    return mask


@pytest.mark.parametrize("detection", ["divergence", "eigenvalue"])
@pytest.mark.parametrize("kernel", ["cubic_spline", "quintic_spline", "wendland_c2"])
def test_lattice_block_flags_exactly_its_outer_layer(detection, kernel):
    x, dx, sides = _block()
    mask = _detect(x, dx, sides, (0.0, 2.0, 0.0, 2.0), kernel, detection)
    outer = (x[:, 0] > 1.0 - dx) | (x[:, 1] > 1.0 - dx)  # the right column and top row
    assert np.all(mask[outer])
    # beyond the outer layer at most the particle diagonally inside the convex corner
    # (the quintic spline's wider support takes it with div r: 1.47 there)
    corner = (x[:, 0] > 1.0 - 2 * dx) & (x[:, 1] > 1.0 - 2 * dx) & ~outer
    extra = mask & ~outer
    assert not np.any(extra & ~corner)
    assert not extra.any() or (kernel, detection) == ("quintic_spline", "divergence")


@pytest.mark.parametrize("detection", ["divergence", "eigenvalue"])
def test_closed_full_box_flags_none(detection):
    x, dx, sides = _block(kinds=("no_slip", "free_slip", "no_slip", "no_slip"))
    assert not _detect(x, dx, sides, (0.0, 1.0, 0.0, 1.0), detection=detection).any()


def test_isolated_particle_is_flagged_by_the_kernel_sum():
    x, dx, sides = _block(kinds=("no_slip", "no_slip", "no_slip", "open"))
    x = np.vstack([x, [[0.5, 1.5]]])  # a splash particle above the block
    mask = _detect(x, dx, sides, (0.0, 1.0, 0.0, 2.0))
    assert mask[-1]


def _tank_setup(n_side=16, jitter=0.0, seed=0, open_top=True):
    """A still water tank 1 x 1 in a box 1 x 1.5 (open top), rho = 1000, g = 9.81."""
    x, dx, _ = _block(n_side)
    rng = np.random.default_rng(seed)
    x = np.clip(x + (rng.random(x.shape) - 0.5) * jitter * dx, 1e-6, 1 - 1e-6)
    N = len(x)
    rho = np.full(N, 1000.0)
    sides = {"left": Side("no_slip"), "right": Side("no_slip"), "bottom": Side("no_slip"),
             "top": Side("open" if open_top else "no_slip")}
    return SceneSetup(x=x, v=np.zeros((N, 2)), m=rho * dx * dx, rho=rho,
                      mu=np.full(N, 1e-3), phase=np.zeros(N, np.int8),
                      bounds=(0.0, 1.0, 0.0, 1.5 if open_top else 1.0), sides=sides,
                      gravity=np.array([0.0, -9.81]), dx=dx)


def _stepper(setup, solver="direct", detection="divergence", **num):
    k = registry.create("kernels", "cubic_spline")
    lap = registry.create("laplacians", "cleary_monaghan")
    sol = registry.create("solvers", solver, rtol=1e-12, maxiter=2000)
    return ISPHStepper(setup, k, lap, sol, 1e-3, 1.3 * setup.dx, Numerics(**num),
                       free_surface=fs.FreeSurface(detection=detection))


def test_hydrostatic_pressure_under_a_free_surface():
    setup = _tank_setup(20)
    st = _stepper(setup)
    state = State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n))
    st.step(state)
    surface = st.surface_mask
    assert np.array_equal(surface, setup.x[:, 1] > 1.0 - setup.dx)  # the top row only
    assert np.all(state.p[surface] == 0.0)
    # p = rho g (H - y) with H the surface (the top row's centres: p = 0 there)
    H = 1.0 - 0.5 * setup.dx
    p_h = 1000.0 * 9.81 * (H - state.x[:, 1])
    err = np.max(np.abs(state.p - p_h)) / (1000.0 * 9.81 * H)
    assert err < 0.01, err


@pytest.mark.parametrize("path", ["fused", "reference"])
def test_closed_box_with_detection_on_is_the_neumann_step(path):
    """No surface particle in a closed full box: the same step as without detection."""
    setup = _tank_setup(12, jitter=0.3, open_top=False)
    a, b = _stepper(setup, pair_path=path), _stepper(setup, detection="none", pair_path=path)
    sa = State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n))
    sb = State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n))
    for _ in range(3):
        a.step(sa)
        b.step(sb)
    assert not a.surface_mask.any()
    assert np.array_equal(sa.x, sb.x) and np.array_equal(sa.p, sb.p)


@pytest.mark.parametrize("shifting", ["none", "fickian"])
def test_fused_and_reference_paths_agree_with_a_free_surface(shifting):
    setup = _tank_setup(14, jitter=0.3, seed=2)
    setup.v = 0.05 * np.column_stack([np.sin(3 * setup.x[:, 1]), np.cos(2 * setup.x[:, 0])])
    a = _stepper(setup, pair_path="fused", shifting=shifting)
    b = _stepper(setup, pair_path="reference", shifting=shifting)
    sa = State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n))
    sb = State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n))
    for _ in range(4):
        a.step(sa)
        b.step(sb)
        assert np.array_equal(a.surface_mask, b.surface_mask)
    assert a.surface_mask.any()
    scale = float(np.max(np.abs(sb.p)))
    assert np.max(np.abs(sa.p - sb.p)) < 1e-9 * scale
    assert np.max(np.abs(sa.x - sb.x)) < 1e-12
    assert np.max(np.abs(sa.v - sb.v)) < 1e-9


def _dirichlet_system():
    """The reduced PPE of a tank step: K_II and its right side."""
    setup = _tank_setup(16, jitter=0.3, seed=3)
    st = _stepper(setup)
    captured = {}
    real = st.solver.solve

    def spy(A, b, x0=None, rtol=None, maxiter=None, nullspace=None):
        captured.update(A=A.copy(), b=b.copy(), nullspace=nullspace)
        return real(A, b, x0=x0, rtol=rtol, maxiter=maxiter, nullspace=nullspace)

    st.solver.solve = spy
    st.step(State(x=setup.x.copy(), v=setup.v.copy(), p=np.zeros(setup.n)))
    return captured


@pytest.fixture(scope="module")
def dirichlet_system():
    return _dirichlet_system()


@pytest.mark.parametrize("name", sorted(registry.list_plugins("solvers")))
def test_every_solver_solves_the_dirichlet_ppe(name, dirichlet_system):
    A, b = dirichlet_system["A"], dirichlet_system["b"]
    assert dirichlet_system["nullspace"] is None  # non-singular: no null space
    assert abs(A - A.T).max() <= 1e-12 * abs(A).max()  # elimination keeps it symmetric
    ref = sp.linalg.spsolve(A.tocsc(), b)
    solver = registry.create("solvers", name, rtol=1e-10, maxiter=2000)
    x, info = solver.solve(A, b)
    assert info.converged, info
    assert np.linalg.norm(x - ref) <= 1e-6 * np.linalg.norm(ref)


def test_open_side_particles_are_removed_and_counted(tmp_path):
    """A slab moving up through an open top: the particles leaving are removed, counted,
    and the snapshots keep the particle dimension (NaN for the removed)."""
    from sphlab.simulation import Simulation

    cfg = C.resolve({
        "scene": {"name": "box", "size": [1.0, 1.0],
                  "sides": {"top": "open", "bottom": "open", "left": "free_slip",
                            "right": "free_slip"},
                  "fill": [{"shape": "rectangle", "bounds": [0.0, 1.0, 0.1, 0.9]}],
                  "velocity": {"profile": "uniform", "u": 0.0, "v": 1.0}},
        "particles": {"n": 400}, "time": {"dt": 0.01, "t_end": 0.2, "output_every": 0.1},
        "physics": {"viscosity": 0.0, "gravity": 0.0},
        "free_surface": {"detection": "divergence"}, "checkpoint": {"every_steps": 0}})
    sim = Simulation(cfg)
    n0 = sim.setup.n
    assert sim.run(progress=False).status == "ok"
    ds = sim.dataset()
    removed = ds["n_removed"].values
    assert removed[0] == 0 and removed[-1] > 0 and np.all(np.diff(removed) >= 0)
    assert ds["n_particles_active"].values[-1] == n0 - removed[-1] == sim.setup.n
    assert ds.sizes["particle"] == n0 and ds.attrs["n_particles"] == n0
    last_y = ds["y"].values[-1]
    assert np.isnan(last_y).sum() == removed[-1]
    assert np.all(last_y[np.isfinite(last_y)] <= 1.0)
    assert np.all(ds["free_surface"].values[-1][np.isnan(last_y)] == -1)
    assert set(np.unique(ds["free_surface"].values[-1])) <= {-1, 0, 1}
    path = tmp_path / "jet.nc"
    ds.to_netcdf(path)  # writes with the removed particles' fill values


def test_probe_interpolation_is_exact_for_linear_fields():
    rng = np.random.default_rng(4)
    x = rng.random((600, 2))
    V = np.full(600, 1.0 / 600)
    k = registry.create("kernels", "wendland_c2")
    q = np.column_stack([3.0 + 2.0 * x[:, 0] - 5.0 * x[:, 1], -x[:, 0] + 0.5 * x[:, 1]])
    pts = np.array([[0.5, 0.5], [0.03, 0.5], [0.5, 0.99], [0.2, 0.7]])  # inside, edges
    out = interpolate(pts, x, V, q, k, 0.08)
    exact = np.column_stack([3.0 + 2.0 * pts[:, 0] - 5.0 * pts[:, 1],
                             -pts[:, 0] + 0.5 * pts[:, 1]])
    assert np.max(np.abs(out - exact)) < 1e-10
    assert np.all(np.isnan(interpolate(np.array([[5.0, 5.0]]), x, V, q, k, 0.08)))


def test_probes_in_the_run_dataset():
    from sphlab.simulation import Simulation

    cfg = C.resolve({
        "scene": {"name": "box", "size": [1.0, 1.2], "sides": {"top": "open"},
                  "fill": [{"shape": "rectangle", "bounds": [0.0, 1.0, 0.0, 1.0]}],
                  "density": 1000.0},
        "particles": {"n": 400}, "time": {"dt": 0.005, "t_end": 0.02, "output_every": 0.01},
        "physics": {"viscosity": 1e-3, "gravity": 9.81},
        "free_surface": {"detection": "eigenvalue"}, "checkpoint": {"every_steps": 0},
        "probes": [{"position": [0.5, 0.25], "name": "deep"},
                   {"position": [0.5, 1.19], "quantities": ["pressure"]}]})
    sim = Simulation(cfg)
    sim.run(progress=False)
    ds = sim.dataset()
    assert ds["probe_pressure"].dims == ("time", "probe")
    assert ds["probe_pressure"].attrs["units"] == "Pa"
    assert list(ds["probe_name"].values) == ["deep", "probe_1"]
    p_deep = ds["probe_pressure"].values[-1, 0]
    H = 1.0 - 0.5 * sim.setup.dx
    assert abs(p_deep - 1000 * 9.81 * (H - 0.25)) < 0.02 * 1000 * 9.81 * H
    assert np.isnan(ds["probe_pressure"].values[-1, 1])  # above the surface: dry
    assert np.all(np.isnan(ds["probe_u"].values[:, 1]))  # not asked for


def _write(tmp_path, cfg):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


BASE = {"scene": {"name": "box", "sides": {"top": "open"}}, "particles": {"n": 100},
        "time": {"dt": 0.01, "t_end": 0.02, "output_every": 0.01}}


@pytest.mark.parametrize("extra, words", [
    ({"free_surface": {"detection": "normal"}},
     ["free_surface.detection", "divergence", "eigenvalue"]),
    ({"probes": [{"position": [0.5, 3.0]}]}, ["probes[0].position", "outside the domain"]),
    ({"probes": [{"position": [0.5, 0.5], "quantities": ["vorticity"]}]},
     ["probes.0.quantities.0", "pressure", "velocity"]),
    ({"scene": {"name": "box", "sides": {"top": "outlet"}}},
     ["scene.sides.top.kind", "open"]),
])
def test_bad_input_exits_2_naming_the_key(tmp_path, capsys, extra, words):
    from sphlab.cli import main

    cfg = {**BASE, **extra}
    out = tmp_path / "out.nc"
    rc = main(["run", str(_write(tmp_path, cfg)), "-o", str(out), "--no-plots"])
    err = capsys.readouterr().err
    assert rc == 2
    for w in words:
        assert w in err, err
    assert not out.exists()


def test_dam_break_metrics_against_the_tables():
    """The metrics read the bundled tables: the experiment itself scores 0, a front 10 %
    ahead scores 0.1 (and the height likewise)."""
    import xarray as xr

    from sphlab import free_surface_cases as fsc

    a, g = 0.05715, 9.81
    T_e, Z_e = fsc.martin_moyce_front()
    tau_e, eta_e = fsc.martin_moyce_height()
    t = np.linspace(0.0, 0.2, 2001)
    front = np.interp(t * np.sqrt(2 * g / a), T_e, Z_e) * a
    height = np.interp(t * np.sqrt(g / a), tau_e, eta_e) * 2 * a
    for scale, expected in ((1.0, 0.0), (1.1, 0.1)):
        ds = xr.Dataset({"front_position": ("time", scale * front),
                         "column_height": ("time", scale * height)}, coords={"time": t})
        m = fsc.dam_break_metrics(ds, a, 2 * a, g)
        # (the series is sampled every 1e-4 s and interpolated back at the table's times)
        assert abs(m["front_error_martin_moyce_max"] - expected) < 1e-3
        assert abs(m["height_error_martin_moyce_max"] - expected) < 1e-3
        assert m["front_points_martin_moyce"] == np.sum(T_e <= 3.0)
        if scale == 1.0:
            assert abs(m["front_time_offset_martin_moyce"]) < 1e-6
    assert len(fsc.koshizuka_oka_front()[0]) == 9
    # a front that runs the experiment's course 0.3 earlier: a lead of 0.3, no error left
    T = t * np.sqrt(2 * g / a)
    ahead = np.interp(T + 0.3, T_e, Z_e) * a
    ds = xr.Dataset({"front_position": ("time", ahead), "column_height": ("time", height)},
                    coords={"time": t})
    m = fsc.dam_break_metrics(ds, a, 2 * a, g)
    assert m["front_error_martin_moyce_max"] > 0.1
    assert abs(m["front_time_offset_martin_moyce"] - 0.3) < 1e-6
    assert m["front_error_martin_moyce_offset_max"] < 2e-3


def test_dam_break_column_height_follows_the_top_of_the_column():
    """The column height is the top of the contiguous column of particles at the back
    wall: a column of 10 particles (spacing dx) reads 10 dx; spreading the second row
    sideways does not change it (the strip-area measure it replaced read the count of
    particles within 2 dx of the wall, so a column that lowers by spreading sideways
    kept its full height); lowering the top particle lowers it; a particle thrown up the
    wall above a gap is ignored."""
    from sphlab import free_surface_cases as fsc

    dx, bounds = 0.1, (0.0, 4.0, 0.0, 3.0)
    col = np.array([[0.05, 0.05 + k * dx] for k in range(10)])
    second = col + [dx, 0.0]
    h = fsc.dam_break_diagnostics(np.vstack([col, second]), bounds, dx)["column_height"]
    assert abs(h - 1.0) < 1e-12
    spread = second + [0.5 * dx, 0.0]
    assert abs(fsc.dam_break_diagnostics(np.vstack([col, spread]), bounds, dx)[
        "column_height"] - 1.0) < 1e-12
    low = col.copy()
    low[-1, 1] -= 0.04
    assert abs(fsc.dam_break_diagnostics(np.vstack([low, second]), bounds, dx)[
        "column_height"] - 0.96) < 1e-12
    thrown = np.vstack([col, second, [[0.05, 2.0]]])
    assert abs(fsc.dam_break_diagnostics(thrown, bounds, dx)[
        "column_height"] - 1.0) < 1e-12


def test_impact_metrics_against_lobovsky():
    """The far-wall metrics read the bundled records at the probes that sit at the
    sensors: the experiment itself scores 0 (arrival, mean) and 1 (peak ratio); the same
    record 0.2 later and 20 % higher scores 0.2 and 1.2; a probe off the sensors and a
    geometry other than Lobovsky's give nothing."""
    import xarray as xr

    from sphlab import free_surface_cases as fsc

    H, g, rho = 0.3, 9.81, 1000.0
    bounds = (0.0, 1.61, 0.0, 0.6)
    assert fsc.is_lobovsky_geometry(bounds, 0.6, H)
    assert not fsc.is_lobovsky_geometry(bounds, 0.3, H)
    assert not fsc.is_lobovsky_geometry((0.0, 0.2286, 0.0, 0.17), 0.05715, 0.1143)
    t = np.linspace(0.0, 1.2, 6001)
    tau = t * np.sqrt(g / H)
    sensors = (1, 3, 4)
    heights = [fsc.LOBOVSKY_SENSORS[k] * H for k in sensors] + [0.2]  # last: no sensor
    for shift, scale in ((0.0, 1.0), (0.2, 1.2)):
        cols = [scale * np.interp(tau - shift, *fsc.lobovsky_wall_pressure(k)) for k in
                sensors]
        P = np.column_stack(cols + [np.ones_like(t)]) * rho * g * H
        ds = xr.Dataset({"probe_pressure": (("time", "probe"), P)},
                        coords={"time": t, "probe_x": ("probe", [1.6097] * 4),
                                "probe_y": ("probe", heights)},
                        attrs={"dx": 0.015})
        assert fsc.lobovsky_probes(ds, bounds, H) == {1: 0, 3: 1, 4: 2}
        m = fsc.impact_pressure_metrics(ds, bounds, H, g, rho)
        for k in sensors:
            # (within the records' spacing near the rise, 0.045: a scaled rise crosses
            # the 0.1 threshold a little earlier)
            assert abs(m[f"impact_arrival_error_sensor{k}"] - shift) < 0.05, (k, m)
            assert abs(m[f"impact_peak_ratio_sensor{k}"] - scale) < 0.02, (k, m)
        if shift == 0.0:  # (a shifted record's window mean is not 1.2 x the record's)
            for k in sensors:
                assert abs(m[f"impact_mean_error_sensor{k}"]) < 0.02, (k, m)
        assert not any("sensor2" in key for key in m)


def test_lobovsky_config_runs_and_reports_the_impact_metrics(tmp_path):
    """The shipped impact case runs (a few steps) and its dataset carries the sensors'
    metrics (NaN arrival before the surge gets there), not the Martin & Moyce ones."""
    import xarray as xr

    from sphlab.cli import main

    out = tmp_path / "lob.nc"
    rc = main(["run", "configs/reference/dam_break_lobovsky.yaml", "-o", str(out),
               "--no-plots", "--no-progress", "--set", "time.t_end=0.01"])
    assert rc == 0
    attrs = xr.load_dataset(out).attrs
    assert {f"metric_impact_peak_ratio_sensor{k}" for k in (1, 3, 4)} <= set(attrs)
    assert np.isnan(attrs["metric_impact_arrival_error_sensor1"])
    assert not any("martin_moyce" in k for k in attrs)


def test_elliptic_drop_exact_solution():
    """The semi-axis ODE: short times follow a = R exp(-A0 t) (A nearly constant while
    a ~ b); once a < b, dA/dt < 0 and the drop stretches more slowly than that."""
    from sphlab.free_surface_cases import elliptic_drop_semi_axis

    t = np.array([1e-3, 0.01, 0.5, 1.0])
    a = elliptic_drop_semi_axis(t, 1.0, 1.0)
    assert abs(a[0] - np.exp(-1e-3)) < 1e-8
    assert abs(a[1] - np.exp(-0.01)) < 1e-6
    assert np.exp(-0.5) < a[2] and a[3] < a[2]
