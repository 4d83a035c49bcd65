"""Stability envelopes: the horizon, the bisection on dt, a known limit found, resume over
crashing probes, study parts; and the study-figure helpers (Pareto ties, fit quality,
label placement).

The envelope studies are tiny (a few hundred particles, 200 steps a probe, a handful of
probes) so the file runs in about a minute on two busy cores.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from sphlab import bench
from sphlab import config as C
from sphlab.bench import next_probe, order_fit, pareto_front, probe_outcome
from sphlab.study import horizon_seconds, load_studies, parse_study, with_horizon

#: a periodic box with a slow Taylor-Green flow: no walls, negligible advection, no
#: gravity, no shifting; the explicit viscous term is the only thing that can go unstable
VISCOUS_ONLY = {
    "scene": {"name": "box", "size": [1.0, 1.0], "placement": "poisson_disk",
              "sides": {s: "periodic" for s in ("left", "right", "bottom", "top")},
              "velocity": {"profile": "taylor_green", "U": 0.01}},
    "particles": {"n": 400},
    "time": {"dt": 0.001, "t_end": 1.0, "output_every": 100.0},
    "physics": {"viscosity": 0.1},
    "solver": {"name": "pyamg_rs", "rtol": 1.0e-8},
    "checkpoint": {"every_steps": 0, "every_minutes": 0},
}
SPINDOWN = {"scene": {"name": "vortex_spindown", "placement": "lattice"},
            "particles": {"n": 196},
            "time": {"dt": 0.005, "t_end": 0.06, "output_every": 10.0},
            "physics": {"viscosity": 0.00118},
            "shifting": {"method": "fickian"},
            "checkpoint": {"every_steps": 0, "every_minutes": 0}}


def bench_main(study: Path, out: Path, workers: int = 2, quick: bool = False) -> int:
    args = argparse.Namespace(study=str(study), output=str(out), workers=workers,
                              scheduler=None, quick=quick, vtk=False)
    return bench.main(args)


def write_study(tmp: Path, spec: dict, name: str = "study.yaml") -> Path:
    p = tmp / name
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


# --------------------------------------------------------------------------- pure parts
def _bisect(limit: float, lo: float, hi: float, start: float, rtol: float) -> dict:
    outcomes: dict[float, str] = {}
    while (dt := next_probe(outcomes, lo, hi, start, rtol)) is not None:
        outcomes[dt] = "stable" if dt <= limit else "unstable"
        assert len(outcomes) < 40
    return outcomes


@pytest.mark.parametrize("limit, start", [(0.0123, 0.001), (0.0123, 0.3), (2e-5, 0.01)])
def test_bisection_brackets_a_threshold_to_the_tolerance(limit, start):
    oc = _bisect(limit, 1e-5, 0.5, start, 0.05)
    s = max(d for d, o in oc.items() if o == "stable")
    u = min(d for d, o in oc.items() if o == "unstable")
    assert s <= limit < u
    assert u / s <= 1.05 * (1 + 1e-3)  # rounding to 4 digits
    assert oc == _bisect(limit, 1e-5, 0.5, start, 0.05)  # deterministic: resumable


def test_bisection_stops_at_the_ends_of_the_range():
    oc = _bisect(10.0, 1e-5, 0.5, 0.01, 0.1)  # stable everywhere
    assert max(oc) == 0.5 and set(oc.values()) == {"stable"}
    oc = _bisect(1e-9, 1e-5, 0.5, 0.01, 0.1)  # unstable everywhere
    assert min(oc) == 1e-5 and set(oc.values()) == {"unstable"}
    assert next_probe({0.01: "undetermined"}, 1e-5, 0.5, 0.01, 0.1) is None


def test_probe_outcomes():
    assert probe_outcome("ok", "") == "stable"
    assert probe_outcome("diverged", "CFL number 3 above checks.cfl_max = 2.0") == "unstable"
    assert probe_outcome("failed", "worker process died (exit code 3)") == "unstable"
    assert probe_outcome("failed", "time limit (3 s)") == "undetermined"


def test_horizon_is_the_longest_of_its_terms():
    scales = {"t_flow": 8.0, "t_viscous": 100.0}
    assert horizon_seconds({"steps": 200}, 0.01) == pytest.approx(2.0)
    assert horizon_seconds({"steps": 200, "flow_throughs": 0.5}, 0.01, scales) == 4.0
    assert horizon_seconds({"steps": 200, "flow_throughs": 0.5}, 0.05, scales) == 10.0
    assert horizon_seconds({"steps": 1, "viscous_times": 0.1}, 0.01, scales) == 10.0
    nan = {"t_flow": math.nan, "t_viscous": math.nan}  # fluid at rest, inviscid
    assert horizon_seconds({"steps": 10, "flow_throughs": 1.0}, 0.1, nan) == 1.0


def test_every_case_of_a_map_runs_the_same_horizon():
    spec = {"problems": {"spindown": SPINDOWN},
            "axes": {"time.dt": [0.001, 0.004, 0.02]},
            "stability": {"horizon": {"steps": 50, "flow_throughs": 0.1}},
            "quick": {"stability": {"horizon": {"steps": 20}}}}
    plain = parse_study({**spec, "stability": {}}, "s.yaml", base_dir=".")
    for quick in (False, True):
        st = parse_study(spec, "s.yaml", quick=quick, base_dir=".")
        for c in st.cases:
            # applied where the case runs (the scene gives L and U): t_end of the run
            _, cfg = with_horizon(st.problems[0].raw, c.overrides, quick, c.horizon)
            m = round(math.sqrt(cfg.particles.n))  # lattice: the corner is fastest
            L, U = 1.0, 0.25 * math.hypot(0.5 - 0.5 / m, 0.5 - 0.5 / m)
            steps = 20 if quick else 50
            want = max(steps * cfg.time.dt, 0.1 * L / U)
            assert cfg.time.t_end == pytest.approx(want, rel=1e-9)
        assert st.spec["stability"]["horizon"]["steps"] == (20 if quick else 50)
    # the horizon is part of the case's identity (a changed horizon reruns the case)
    assert {c.config_hash for c in plain.cases}.isdisjoint(c.config_hash for c in st.cases)
    # a horizon in steps alone needs no scene: t_end is set at once
    st = parse_study({**spec, "stability": {"horizon": {"steps": 30}}}, "s.yaml",
                     base_dir=".")
    assert [c.cfg.time.t_end for c in st.cases] == pytest.approx([0.03, 0.12, 0.6])


@pytest.mark.parametrize("change, words", [
    ({"stability": {"envelope": {"dt": [1e-4, 1e-2]}}}, ["envelope", "horizon"]),
    ({"stability": {"horizon": {}}}, ["horizon", "steps"]),
    ({"stability": {"horizon": {"steps": 10}, "envelope": {"dt": [0.1, 0.01]}}},
     ["envelope.dt", "bracket"]),
    ({"stability": {"horizon": {"steps": 10}, "envelope": {}},
      "axes": {"time.dt": [0.01, 0.02]}}, ["time.dt", "bisects"]),
    ({"stability": {"horizon": {"stepz": 10}}}, ["stepz", "flow_throughs"]),
    ({"timing": {"repeats": 0}}, ["timing.repeats"]),
])
def test_bad_stability_settings_name_the_key(tmp_path, capsys, change, words):
    spec = {"problems": {"spindown": SPINDOWN}, **change}
    assert bench_main(write_study(tmp_path, spec), tmp_path / "out") == 2
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert not (tmp_path / "out").exists()


def test_pareto_front_ties_identical_cases():
    # two mathematically identical variants timed 8.5 and 8.1 ms: both on the front
    cost = np.array([8.5, 8.1, 3.0, 20.0, 12.0])
    err = np.array([0.01, 0.01, 0.05, 0.005, 0.02])
    assert pareto_front(cost, err, cost_rtol=0.1).tolist() == [True, True, True, True,
                                                                 False]
    # without the tolerance the slower twin is dominated
    assert not pareto_front(cost, err, cost_rtol=0.0)[0]


def test_order_fit_reports_quality_and_monotonicity():
    dx = np.array([0.1, 0.05, 0.025])
    p, r2, mono = order_fit(dx, 3.0 * dx**2)
    assert p == pytest.approx(2.0) and r2 == pytest.approx(1.0) and mono
    p, r2, mono = order_fit(dx, np.array([7.0e-2, 2.2e-2, 4.1e-2]))  # the series
    assert not mono and r2 < 0.6 and math.isfinite(p)


def test_labels_do_not_overlap_or_leave_the_axes():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.text import Text

    from sphlab.plotting import place_labels

    rng = np.random.default_rng(1)
    x = np.concatenate([rng.uniform(1, 1.2, 8), [9.9]])
    y = np.concatenate([rng.uniform(1, 1.2, 8), [9.9]])
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    ax.scatter(x, y)
    ax.set_xlim(0, 10)
    ax.set_ylim(0, 10)
    fig.canvas.draw()
    anns = place_labels(ax, x, y, [f"case number {k}" for k in range(len(x))])
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [Text.get_window_extent(a, r) for a in anns]  # the text, not the leader
    frame = ax.get_window_extent(r)
    for k, b in enumerate(boxes):
        assert frame.x0 <= b.x0 and b.x1 <= frame.x1 and frame.y0 <= b.y0 and b.y1 <= frame.y1
        for b2 in boxes[:k]:
            assert not b.overlaps(b2)
    plt.close(fig)


# --------------------------------------------------------------------------- the envelope
def _viscous_limit(cfg_raw: dict) -> tuple[float, float]:
    """(2 / spectral radius of the explicit viscous term, 0.125 h^2 / nu): the exact
    forward-Euler limit of the Morris viscosity on this cloud, and the stepper's rule."""
    from sphlab.simulation import Simulation

    sim = Simulation(C.resolve(cfg_raw, {}))
    st = sim.stepper
    pairs = st.pairs(sim.state.x)
    v = np.random.default_rng(0).standard_normal(sim.state.v.shape)
    lam = 0.0
    for _ in range(300):  # power iteration: the most negative eigenvalue dominates
        a = st.viscous_acceleration(pairs, v)
        lam = float(np.linalg.norm(a) / np.linalg.norm(v))
        v = a / np.linalg.norm(a)
    nu = cfg_raw["physics"]["viscosity"]
    return 2.0 / lam, 0.125 * st.h**2 / nu


def test_bisection_finds_the_explicit_viscous_limit(tmp_path):
    """dt_max of a flow whose only instability is the explicit viscous term lies within
    20 % of the forward-Euler limit of that term, and above the stepper's 0.125 h^2/nu."""
    spec = {"name": "viscous", "problems": {"tg": VISCOUS_ONLY},
            "stability": {"horizon": {"steps": 200},
                          "envelope": {"dt": [1e-4, 1.0], "rtol": 0.05}},
            "reference": {"use": "none"}}
    out = tmp_path / "out"
    assert bench_main(write_study(tmp_path, spec), out) == 0
    ds = xr.load_dataset(out / "study.nc")
    exact, rule = _viscous_limit(VISCOUS_ONLY)
    dt_max = float(ds["dt_max"].item())
    assert str(ds["envelope_bound"].item()) == "bracketed"
    assert abs(dt_max / exact - 1.0) < 0.2, (dt_max, exact)
    assert float(ds["dt_unstable"].item()) / dt_max <= 1.05 * 1.001
    assert dt_max > rule  # the stepper's rule of thumb is on the safe side
    assert float(ds["dt_limit_viscous"].item()) == pytest.approx(rule, rel=1e-9)
    check = str(ds["dt_max_check"].item())
    assert "kinetic energy" in check or "CFL" in check or "mechanical energy" in check
    assert int(ds.attrs["horizon_steps"]) == 200
    # the run at dt_max ran the horizon: 200 steps
    assert float(ds["n_steps"].item()) == 200
    assert (out / "envelope_tg.png").is_file()


def test_envelope_study_over_crashing_probes_stays_resumable(tmp_path):
    """A part whose probes kill their worker is recorded (unstable at every dt, with the
    reason) beside a part that runs; rerunning runs nothing, a deleted probe runs again."""
    spec = {
        "name": "crashy",
        "set": {"time.output_every": 10.0},
        "stability": {"horizon": {"steps": 12},
                      "envelope": {"dt": [0.002, 0.02], "rtol": 0.3, "start": 0.005}},
        "reference": {"use": "none"},
        "parts": {
            "dying": {"problems": {"spindown": SPINDOWN},
                      "axes": {"solver.name": ["test_bench:DyingSolver"]}},
            "fine": {"problems": {"spindown": SPINDOWN},
                     "axes": {"physics.viscosity": [0.00118, 0.0118]}},
        },
    }
    study = write_study(tmp_path, spec)
    out = tmp_path / "out"
    assert bench_main(study, out) == 0
    dying = xr.load_dataset(out / "dying" / "study.nc")
    assert str(dying["envelope_bound"].item()) == "unstable_at_smallest"
    assert "exit code 3" in str(dying["probe_reason"].values.ravel()[0])
    assert np.isnan(float(dying["dt_max"].item()))
    fine = xr.load_dataset(out / "fine" / "study.nc")
    assert (fine["envelope_bound"].values != "excluded").all()
    assert (out / "envelopes.txt").is_file()
    files = sorted((out).glob("*/cases/*.nc"))
    assert len(files) == int(dying["n_probes"].sum()) + int(fine["n_probes"].sum())
    before = {p: p.stat().st_mtime_ns for p in files}
    assert bench_main(study, out) == 0  # resumes: nothing runs again
    assert before == {p: p.stat().st_mtime_ns for p in files}
    victim = next(p for p in files if "dying" in str(p))
    victim.unlink()
    assert bench_main(study, out) == 0
    after = {p: p.stat().st_mtime_ns for p in sorted(out.glob("*/cases/*.nc"))}
    assert set(after) == set(before)
    assert [p for p in after if after[p] != before[p]] == [victim]
    again = xr.load_dataset(out / "dying" / "study.nc")
    assert again["probe_dt"].equals(dying["probe_dt"])


def test_shipped_extremes_study_has_the_mission_axes():
    path = Path(__file__).resolve().parents[1] / "configs" / "studies" / "extremes.yaml"
    for quick in (False, True):
        parts = {s.part: s for s in load_studies(path, quick=quick)}
        assert set(parts) >= {"viscosity", "density_ratio", "disorder", "plugins"}
        hz = {tuple(sorted(s.stability["horizon"].items())) for s in parts.values()}
        assert len(hz) == 1  # one horizon for every point of every part
        visc = parts["viscosity"].axis("viscosity").values
        assert min(visc) == 1e-5 and max(visc) == 1.0
        assert set(parts["density_ratio"].axis("density_ratio").values) == {1, 10, 100, 1000}
        from sphlab.registry import list_plugins

        plug = parts["plugins"]
        assert set(plug.axis("kernel").values) == set(list_plugins("kernels"))
        assert set(plug.axis("laplacian").values) == set(list_plugins("laplacians"))


def test_a_stability_map_runs_every_case_to_the_horizon(tmp_path):
    """A dt x viscosity map with a horizon in steps and flow-through times: every case's
    run reaches the longer of the two, recorded in the study dataset; the map is drawn
    with the theoretical limits."""
    spec = {"name": "map", "problems": {"spindown": SPINDOWN},
            "axes": {"time.dt": [0.002, 0.01], "physics.viscosity": [0.00118, 0.0118]},
            "stability": {"horizon": {"steps": 8, "flow_throughs": 0.05}},
            "reference": {"use": "none"}}
    out = tmp_path / "out"
    assert bench_main(write_study(tmp_path, spec), out) == 0
    ds = xr.load_dataset(out / "study.nc")
    U = 0.25 * math.hypot(0.5 - 0.5 / 14, 0.5 - 0.5 / 14)
    for dt in (0.002, 0.01):
        want = max(8 * dt, 0.05 / U)
        assert np.allclose(ds["t_end"].sel(dt=dt).values, want)
        assert np.allclose(ds["t_reached"].sel(dt=dt).values, want)
    assert ds.attrs["horizon_steps"] == 8 and ds.attrs["horizon_flow_throughs"] == 0.05
    assert np.all(np.isfinite(ds["dt_limit_viscous"].values))
    assert np.allclose(ds["dt_limit_viscous"].sel(viscosity=0.0118).values,
                       0.125 * (1.3 / 14) ** 2 / 0.0118)
    assert (out / "stability_spindown_dt_viscosity.png").is_file()
