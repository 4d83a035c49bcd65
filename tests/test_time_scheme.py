"""``time.scheme``: the chapter's first-order projection step against the locally
Richardson-extrapolated step (sphlab.stepper.ISPHStepper._step_richardson).

The observed order in time is fitted the Devito way: the same particles (a periodic
Taylor-Green lattice, so every run starts from the same state and the particles keep
their identity) advanced to the same time with a ladder of steps, each against a run of
the extrapolated scheme at a much smaller step; the log-log slope of the error against
dt is the order."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sphlab import config as C
from sphlab.simulation import Simulation
from sphlab.stepper import State

ROOT = Path(__file__).resolve().parents[1]
TG = ROOT / "configs" / "reference" / "taylor_green.yaml"
T_END = 0.08


def _tg(scheme: str, dt: float) -> float:
    """Amplitude of the Taylor-Green mode at T_END in a 16^2 run (no shifting: the lattice
    is still stable at t = 0.08, and the shift's own dt dependence stays out of the fit):
    A = sum v . u_TG / sum |u_TG|^2 at the particles' positions. The mode is what the
    step's time error changes smoothly; the particle-scale part of v also depends on the
    number of steps (each projection is approximate), which no extrapolation in dt
    removes (docs/operators.md, session 11)."""
    cfg = C.load(TG, {"particles.n": 256, "time.dt": dt, "time.t_end": T_END,
                      "time.output_every": T_END, "time.scheme": scheme,
                      "shifting.method": "none", "solver.rtol": 1e-12})
    sim = Simulation(cfg)
    status = sim.run(progress=False)
    assert status.status == "ok", status.reason
    assert sim.state.t == pytest.approx(T_END, abs=1e-12)
    x, v = sim.state.x, sim.state.v
    k = 2.0 * np.pi
    u = np.column_stack([-np.cos(k * x[:, 0]) * np.sin(k * x[:, 1]),
                         np.sin(k * x[:, 0]) * np.cos(k * x[:, 1])])
    return float(np.sum(v * u) / np.sum(u * u))


@pytest.fixture(scope="module")
def reference() -> float:
    return _tg("richardson", 2.5e-4)


def _order(errors: list[float], dts: list[float]) -> float:
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


def test_first_order_step_and_its_extrapolation(reference):
    """The chapter's step: error in the mode's amplitude first order in dt (measured
    1.02); the extrapolated step: 7-10x smaller at every dt of the ladder (measured
    6.1e-4 / 2.7e-4 / 1.0e-4 against 4.4e-3 / 2.2e-3 / 1.1e-3; taking v_2 without the
    extrapolation would halve the first-order error only)."""
    dts = [4e-3, 2e-3, 1e-3]
    first = [abs(_tg("first_order", dt) - reference) for dt in dts]
    assert 0.85 <= _order(first, dts) <= 1.2, first
    rich = [abs(_tg("richardson", dt) - reference) for dt in dts]
    assert all(r < 0.2 * f for r, f in zip(rich, first, strict=True)), (rich, first)


def test_one_step_is_the_extrapolation_of_three_first_order_steps():
    """The step equals 2 x_2 - x_1 / 2 v_2 - v_1 of the stepper's own first-order steps,
    taken across the periodic sides, with the particles wrapped into the box."""
    cfg = C.load(TG, {"particles.n": 256, "time.dt": 4e-3, "time.t_end": 1.0,
                      "time.scheme": "richardson", "solver.rtol": 1e-12})
    sim = Simulation(cfg)
    st = sim.stepper
    st.num = replace(st.num, warm_start=0)  # every solve from zero: the same sums
    # move the lattice so that particles sit next to the periodic seams and cross them
    x0 = np.mod(sim.state.x + 0.5 * sim.setup.dx - 0.001, 1.0)
    start = State(x=x0, v=sim.state.v.copy(), p=sim.state.p.copy())
    full = State(x=x0.copy(), v=start.v.copy(), p=start.p.copy())
    half = State(x=x0.copy(), v=start.v.copy(), p=start.p.copy())
    st._step_once(full)
    st.dt = 2e-3
    st._step_once(half)
    st._step_once(half)
    st.dt = 4e-3
    moved = State(x=x0.copy(), v=start.v.copy(), p=start.p.copy())
    rep = st.step(moved)
    assert rep.extra["richardson_evaluations"] == 3
    assert moved.t == pytest.approx(4e-3) and moved.step == 1
    x_expect = st.extrapolate_positions(full.x, half.x)
    np.testing.assert_allclose(moved.v, 2 * half.v - full.v, rtol=0, atol=1e-9)
    np.testing.assert_allclose(moved.x, np.mod(x_expect, 1.0), rtol=0, atol=1e-9)
    assert np.all((moved.x >= 0) & (moved.x < 1.0))


def test_extrapolation_takes_the_nearest_image_across_periodic_sides():
    """x_1 wrapped across the right side and x_2 not (or the other way round): 2 x_2 - x_1
    is taken with the nearest-image difference, on periodic axes only."""
    cfg = C.load(TG, {"particles.n": 256, "time.dt": 4e-3, "time.t_end": 1.0})
    st = Simulation(cfg).stepper
    x_1 = np.array([[0.0005, 0.5], [0.9990, 0.2], [0.3, 0.9995]])
    x_2 = np.array([[0.9997, 0.5], [0.0002, 0.2], [0.3, 0.0001]])
    out = st.extrapolate_positions(x_1, x_2)
    np.testing.assert_allclose(out, [[0.9997 - 0.0008, 0.5], [0.0002 + 0.0012, 0.2],
                                     [0.3, 0.0001 + 0.0006]], atol=1e-12)
    spin = Simulation(C.load(ROOT / "configs" / "vortex_spindown.yaml",
                             {"particles.n": 400, "time.t_end": 0.02})).stepper
    a, b = np.array([[0.1, 0.2]]), np.array([[0.9, 0.2]])
    np.testing.assert_allclose(spin.extrapolate_positions(a, b), [[1.7, 0.2]])  # walls


def test_richardson_runs_in_a_walled_box_and_records_its_scheme(tmp_path):
    """The spin-down (walls, ghost images, reflections) with the extrapolated step: the
    dataset records time_scheme and the three evaluations' iterations."""
    cfg = C.load(ROOT / "configs" / "vortex_spindown.yaml",
                 {"particles.n": 400, "time.t_end": 0.02, "time.dt": 2e-3,
                  "time.output_every": 0.02, "time.scheme": "richardson"})
    sim = Simulation(cfg)
    assert sim.run(progress=False).status == "ok"
    ds = sim.dataset()
    assert ds.attrs["time_scheme"] == "richardson"
    assert ds.attrs["n_steps"] == 10
    first = Simulation(C.load(ROOT / "configs" / "vortex_spindown.yaml",
                              {"particles.n": 400, "time.t_end": 0.02, "time.dt": 2e-3,
                               "time.output_every": 0.02}))
    assert first.run(progress=False).status == "ok"
    ds1 = first.dataset()
    assert ds1.attrs["time_scheme"] == "first_order"
    # three solves a step against one
    its3 = float(ds["solver_iterations"][1:].sum())
    its1 = float(ds1["solver_iterations"][1:].sum())
    assert its3 > 2.0 * its1
    # the same flow: the kinetic energies agree (particle by particle the two differ by
    # ~10 % of max|v| after the first projections of the disordered start, which differ
    # in number: 3 against 1 a step; docs/operators.md, session 11)
    e3, e1 = float(np.sum(sim.state.v ** 2)), float(np.sum(first.state.v ** 2))
    assert e3 == pytest.approx(e1, rel=0.02)


def test_unknown_scheme_is_refused_naming_the_accepted_ones():
    with pytest.raises(C.ConfigError) as err:
        C.load(TG, {"time.scheme": "rk4"})
    msg = str(err.value)
    assert "time.scheme" in msg and "first_order" in msg and "richardson" in msg


def test_richardson_with_a_free_surface_is_refused_with_exit_code_2(tmp_path, capsys):
    """The extrapolated step on the dam break gains energy within 0.1 s (the three
    evaluations detect different surfaces): refused, naming the accepted scheme."""
    from sphlab.cli import main

    out = tmp_path / "db.nc"
    rc = main(["run", str(ROOT / "configs" / "reference" / "dam_break.yaml"), "--quick",
               "--no-plots", "--no-progress", "--set", "time.scheme=richardson",
               "-o", str(out)])
    assert rc == 2
    err = capsys.readouterr().err
    assert "time.scheme" in err and "first_order" in err and "free surface" in err
    assert not out.exists()
