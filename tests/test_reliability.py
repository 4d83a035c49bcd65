"""Reliability (issue 8): checkpoint and resume, interruption, divergence detection.

Small cases only (100-400 particles, tens of steps). The resumed runs are compared with
uninterrupted ones variable by variable; they agree bit for bit (difference 0.0).
"""

from __future__ import annotations

import math
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
import yaml

from sphlab import config as C
from sphlab.checkpoint import CheckpointError, checkpoint_path, load, load_latest, previous_path
from sphlab.cli import main
from sphlab.simulation import SNAP_STOPPED, Simulation

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
#: run-dataset variables that are wall-clock timings (differ between any two runs)
TIMINGS = {"solver_seconds", "setup_seconds", "neighbour_seconds", "operator_seconds",
           "step_seconds"}


def _vortex(**over) -> C.RunConfig:
    """The spin-down (Fickian shifting, AMG-CG warm-started) on a 400-particle lattice."""
    base = {"particles.n": 400, "scene.placement": "lattice", "time.dt": 0.002,
            "time.t_end": 0.08, "time.output_every": 0.03}
    return C.load(ROOT / "configs" / "vortex_spindown.yaml", {**base, **over}, quick=True)


def _tiny(**over) -> C.RunConfig:
    raw = {"scene": {"name": "helpers_scenes:TinyBox"}}
    return C.resolve(raw, over)


def _max_difference(a: xr.Dataset, b: xr.Dataset, metrics: bool = False) -> float:
    """Largest absolute difference over every non-timing variable of two run datasets
    (and their coordinates); the variables and shapes must match, strings and NaN
    patterns be equal, and with ``metrics`` the run metrics too."""
    assert set(a.data_vars) == set(b.data_vars)
    worst = 0.0
    for k in [*a.data_vars, "time", "snapshot_time"]:
        if k in TIMINGS:
            continue
        x, y = a[k].values, b[k].values
        assert x.shape == y.shape, k
        if x.dtype.kind == "O":
            assert (x == y).all(), k
            continue
        if x.size:
            fx, fy = x.astype(float), y.astype(float)
            assert np.array_equal(np.isnan(fx), np.isnan(fy)), k
            d = np.abs(fx - fy)
            if np.isfinite(d).any():
                worst = max(worst, float(np.nanmax(d)))
    if metrics:
        names = {k for k in a.attrs if k.startswith("metric_")}
        assert names == {k for k in b.attrs if k.startswith("metric_")}
        for k in names:
            assert np.array_equal(a.attrs[k], b.attrs[k], equal_nan=True), k
    return worst


@pytest.fixture(scope="module")
def vortex_reference():
    """An uninterrupted 40-step run with checkpoints every 10 steps (the last two kept:
    step 30, and step 20 as the previous one)."""
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "ref.nc"
        sim = Simulation(_vortex(**{"checkpoint.every_steps": 10}))
        status = sim.run(progress=False, output=out)
        assert status.status == "ok"
        ckpt = checkpoint_path(out)
        yield sim.dataset(), {"now": load(ckpt), "prev": load(previous_path(ckpt))}


# --------------------------------------------------------------------------- resume
@pytest.mark.parametrize("which, step", [("prev", 20), ("now", 30)])
def test_resume_is_bit_identical_to_the_uninterrupted_run(vortex_reference, which, step):
    """Simulated kill: a fresh process state restored from the checkpoint at step 20/30
    and run to the end gives the uninterrupted run's dataset exactly (AMG-CG warm start,
    its hierarchy rebuilt from the saved matrix and RNG state, Fickian shifting)."""
    ref, ckpts = vortex_reference
    from sphlab.checkpoint import restore

    sim = Simulation(_vortex(**{"checkpoint.every_steps": 10}))
    restore(sim, ckpts[which])
    assert sim.state.step == step
    assert sim.run(progress=False).status == "ok"
    ds = sim.dataset()
    assert ds.sizes == ref.sizes
    assert _max_difference(ds, ref) == 0.0
    assert list(ds.attrs["resumed_at_steps"]) == [step]


@pytest.mark.parametrize("solver, copies", [("pyamg_rs", False), ("pyamg_cg", False),
                                            ("direct", False), ("cg_jacobi", True)])
def test_the_run_copies_the_set_up_matrix_only_for_a_solver_that_keeps_none(tmp_path, solver,
                                                                         copies):
    """A checkpoint stores the matrix the solver was set up with. A solver that keeps its
    own (AMG: the hierarchy's finest matrix; direct: the factorised one) is asked for it,
    and the run holds no copy (0.28 GiB at 10^6 particles); for any other the run copies
    each set-up matrix. Either way a resumed run is the uninterrupted one, bit for bit."""
    from helpers_scenes import run_and_resume

    cfg = _vortex(**{"solver.name": solver, "time.t_end": 0.04, "checkpoint.every_steps": 5})
    a, b = run_and_resume(cfg, tmp_path / "run.nc")
    for sim in (a, b):
        kept = sim.solver_setup_matrix()
        assert kept is not None and kept.shape == (sim.setup.n, sim.setup.n)
        assert (sim._solver_setup_matrix is not None) == copies
        if not copies:
            assert kept is sim.solver.setup_matrix()
    assert _max_difference(a.dataset(), b.dataset()) == 0.0


def test_rng_owned_by_the_run_makes_runs_reproducible():
    """pyamg draws random start vectors from NumPy's global RNG; the run owns its stream,
    so a run does not depend on what else used np.random, and leaves it untouched."""
    datasets = []
    for seed in (1, 2):
        np.random.seed(seed)
        sim = Simulation(_vortex(**{"time.t_end": 0.02}))
        sim.run(progress=False)
        datasets.append(sim.dataset())
        assert np.random.get_state()[2] == np.random.RandomState(seed).get_state()[2]
    assert _max_difference(*datasets) == 0.0


def test_variable_dt_lands_on_t_end_snapshots_on_crossings_and_resumes(tmp_path):
    """The loop reads stepper.dt before every step: with a dt that changes between steps
    (as adaptive stepping does) the run ends exactly at t_end, snapshots come at the
    first step at or past each multiple of output_every, and a resume is exact."""
    cfg = _tiny(**{"time.t_end": 0.0537, "time.output_every": 0.01,
                   "checkpoint.every_steps": 7})

    def varying(sim):
        step = sim.stepper.step

        def stepped(state):
            rep = step(state)
            sim.stepper.dt = 0.002 + 0.0013 * (state.step % 3)  # 0.002 .. 0.0046
            return rep

        sim.stepper.step = stepped
        return sim

    out = tmp_path / "var.nc"
    a = varying(Simulation(cfg))
    assert a.run(progress=False, output=out).status == "ok"
    assert a.state.t == pytest.approx(0.0537, abs=1e-15)
    t = np.asarray(a.records["time"])
    assert len(set(np.round(np.diff(t), 12))) >= 3  # the steps did vary
    snaps = np.asarray(a.snap_times)
    for k in range(1, 6):  # the first recorded time at or past k * 0.01
        assert t[np.searchsorted(t, k * 0.01 - 1e-12)] in snaps
    assert snaps[-1] == a.state.t and len(snaps) == 7
    b = varying(Simulation(cfg))
    b.restore(previous_path(checkpoint_path(out)))
    assert 0 < b.state.step < a.state.step
    b.run(progress=False)
    assert _max_difference(a.dataset(), b.dataset()) == 0.0


def test_adaptive_time_step_run_resumes_bit_identically(tmp_path):
    """time.adaptive: the step is chosen from the state before every step (CFL, viscous
    and body-force limits); a resume chooses the same steps."""
    cfg = _vortex(**{"time.adaptive": True, "time.dt": 0.2, "time.t_end": 1.0,
                     "time.output_every": 0.25, "checkpoint.every_steps": 4})
    out = tmp_path / "adaptive.nc"
    a = Simulation(cfg)
    assert a.run(progress=False, output=out).status == "ok"
    assert a.state.t == pytest.approx(1.0, abs=1e-15)
    dts = np.asarray(a.records["dt"][1:-1])
    assert dts.max() < 0.2 and np.ptp(dts) > 0  # the CFL limit, varying with max|v|
    b = Simulation(cfg)
    b.restore(previous_path(checkpoint_path(out)))
    b.run(progress=False)
    assert _max_difference(a.dataset(), b.dataset()) == 0.0


def test_stateful_scene_diagnostics_continue_after_resume(tmp_path):
    cfg = C.resolve({"scene": {"name": "helpers_scenes:StatefulDiagnostics"}},
                    {"checkpoint.every_steps": 4})
    a = Simulation(cfg)
    a.run(progress=False, output=tmp_path / "s.nc")
    b = Simulation(cfg)
    b.restore(checkpoint_path(tmp_path / "s.nc"))
    b.run(progress=False)
    assert a.diag_records["calls"][-1] == len(a.records["time"])
    assert _max_difference(a.dataset(), b.dataset()) == 0.0


# --------------------------------------------------------------------------- checkpoint files
def test_truncated_checkpoint_is_reported_and_the_previous_one_used(vortex_reference,
                                                                    tmp_path, capsys):
    ref, _ = vortex_reference
    out = tmp_path / "spin.nc"
    sim = Simulation(_vortex(**{"checkpoint.every_steps": 10}))
    sim.run(progress=False, output=out)  # leaves checkpoints at step 30 and, prev, 20
    ckpt = checkpoint_path(out)
    data = ckpt.read_bytes()
    ckpt.write_bytes(data[: len(data) // 2])  # torn on disk
    with pytest.raises(CheckpointError, match="truncated or corrupt"):
        load(ckpt)
    assert load_latest(ckpt)[1] == previous_path(ckpt)
    sets = ["particles.n=400", "scene.placement=lattice", "time.dt=0.002",
            "time.t_end=0.08", "time.output_every=0.03", "checkpoint.every_steps=10"]
    rc = main(["run", str(ROOT / "configs" / "vortex_spindown.yaml"), "-o", str(out),
               "--quick", "--no-plots", "--no-progress", "--resume",
               *[arg for s in sets for arg in ("--set", s)]])
    err = capsys.readouterr().err
    assert rc == 0
    assert "truncated or corrupt" in err and "using the previous checkpoint" in err
    assert "at step 20" in err
    ds = xr.load_dataset(out)
    assert ds.attrs["status"] == "ok"
    assert _max_difference(ds, ref) == 0.0
    assert not ckpt.exists() and not previous_path(ckpt).exists()  # finished: removed


def test_no_usable_checkpoint_is_bad_input(tmp_path, capsys):
    out = tmp_path / "none.nc"
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text("scene: {name: 'helpers_scenes:TinyBox'}\n")
    assert main(["run", str(cfg_file), "-o", str(out), "--resume", "--no-plots"]) == 2
    assert "no checkpoint at" in capsys.readouterr().err
    ckpt = checkpoint_path(out)
    ckpt.write_bytes(b"PK\x03\x04 not really a zip")
    previous_path(ckpt).write_bytes(b"")
    assert main(["run", str(cfg_file), "-o", str(out), "--resume", "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert err.count("truncated or corrupt") == 2 and "Traceback" not in err
    assert not out.exists()


def test_resume_with_another_configuration_is_refused_naming_the_keys(tmp_path, capsys):
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text("scene: {name: 'helpers_scenes:TinyBox'}\n")
    out = tmp_path / "t.nc"
    sim = Simulation(_tiny(**{"checkpoint.every_steps": 4}))
    sim.run(progress=False, output=out)
    rc = main(["run", str(cfg_file), "-o", str(out), "--resume", "--no-plots",
               "--set", "physics.viscosity=0.01", "--set", "time.dt=0.001",
               "--set", "checkpoint.every_steps=99"])  # checkpoint.* may differ
    err = capsys.readouterr().err
    assert rc == 2
    assert "physics.viscosity: 0.00118 in the checkpoint, 0.01 now" in err
    assert "time.dt: 0.002 in the checkpoint, 0.001 now" in err
    assert "checkpoint.every_steps" not in err


def test_checkpoint_write_keeps_the_previous_file_until_the_new_one_is_in_place(tmp_path):
    """A failure while the new checkpoint is written leaves the old one untouched."""
    from sphlab import checkpoint as K

    sim = Simulation(_tiny())
    path = tmp_path / "x.ckpt.npz"
    K.save(sim, path)
    before = path.read_bytes()
    orig = np.savez

    def failing(f, **arrays):
        f.write(b"partial")
        raise OSError("disk full")

    np.savez = failing
    try:
        with pytest.raises(OSError, match="disk full"):
            K.save(sim, path)
    finally:
        np.savez = orig
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["x.ckpt.npz"]  # no temporary left


# --------------------------------------------------------------------------- real signals
def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    env["PYTHONWARNINGS"] = "ignore"
    return env


SLOW = {"scene": {"name": "helpers_scenes:SlowBox", "sleep": 0.03},
        "time": {"dt": 0.002, "t_end": 0.12, "output_every": 0.05},
        "checkpoint": {"every_steps": 10}}


@pytest.fixture(scope="module")
def slow_reference():
    sim = Simulation(C.resolve(SLOW))
    assert sim.run(progress=False).status == "ok"
    return sim.dataset()


def _start(tmp_path: Path) -> tuple[subprocess.Popen, Path, Path, list[str]]:
    cfg_file = tmp_path / "slow.yaml"
    cfg_file.write_text(yaml.safe_dump(SLOW))
    out = tmp_path / "slow.nc"
    argv = ["run", str(cfg_file), "-o", str(out), "--no-plots", "--no-progress"]
    proc = subprocess.Popen([sys.executable, "-m", "sphlab.cli", *argv], env=_env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, cfg_file, out, argv


def _wait_for_flush(proc: subprocess.Popen, out: Path, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not (out.exists() and checkpoint_path(out).exists()):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout, "no checkpoint written"
        time.sleep(0.02)


def test_sigkill_leaves_a_readable_dataset_and_a_resumable_checkpoint(tmp_path,
                                                                       slow_reference):
    proc, cfg_file, out, argv = _start(tmp_path)
    try:
        _wait_for_flush(proc, out)
        time.sleep(0.15)  # somewhere after the first flush: any moment will do
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    ds = xr.load_dataset(out)  # complete netCDF, never a torn file
    assert ds.attrs["status"] == "incomplete"
    k = int(ds.attrs["status_step"])
    assert k > 0 and k % 10 == 0 and ds.sizes["time"] == k + 1
    assert "still going" in ds.attrs["status_reason"]
    np.testing.assert_array_equal(ds["kinetic_energy"].values,
                                  slow_reference["kinetic_energy"].values[: k + 1])
    assert main([*argv, "--resume"]) == 0
    done = xr.load_dataset(out)
    assert done.attrs["status"] == "ok"
    assert _max_difference(done, slow_reference) == 0.0


def test_ctrl_c_stops_cleanly_and_prints_the_resume_command(tmp_path, slow_reference):
    proc, cfg_file, out, argv = _start(tmp_path)
    try:
        _wait_for_flush(proc, out)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    ds = xr.load_dataset(out)
    assert ds.attrs["status"] == "failed"
    assert "interrupted by Ctrl-C (SIGINT)" in ds.attrs["status_reason"]
    k = int(ds.attrs["status_step"])
    assert ds.sizes["time"] == k + 1
    assert load(checkpoint_path(out))["meta"]["step"] == k  # checkpoint at the stop
    cmd = err.split("resume with:")[1].strip().splitlines()[0]
    words = shlex.split(cmd)
    assert words[:2] == ["sphlab", "run"] and words[-1] == "--resume"
    assert main(words[1:]) == 0
    assert _max_difference(xr.load_dataset(out), slow_reference) == 0.0


def test_in_process_interrupt_is_deferred_to_the_end_of_the_step(tmp_path):
    """SIGINT raised in the middle of step 3 stops the run after step 3, consistently."""
    sim = Simulation(_tiny(**{"checkpoint.every_steps": 100}))
    step = sim.stepper.step

    def stepped(state):
        if state.step == 2:
            os.kill(os.getpid(), signal.SIGINT)
        return step(state)

    sim.stepper.step = stepped
    status = sim.run(progress=False, output=tmp_path / "i.nc")
    assert status.status == "interrupted" and status.step == 3
    assert sim.state.step == 3 and len(sim.records["time"]) == 4
    assert load(checkpoint_path(tmp_path / "i.nc"))["meta"]["step"] == 3
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


# --------------------------------------------------------------------------- divergence
def test_huge_dt_is_caught_at_the_first_step_with_exit_code_1(tmp_path, capsys):
    """dt = 1 s on the 400-particle spin-down: particles move ~3 dx in the step, the
    pressure solve does not converge, and the first check to fire is either the CFL
    number or the particles leaving the box (which one depends on round-off in the
    unconverged pressure: both are the right diagnosis at step 1)."""
    cfg_file = ROOT / "configs" / "vortex_spindown.yaml"
    out = tmp_path / "big.nc"
    rc = main(["run", str(cfg_file), "-o", str(out), "--quick", "--no-plots",
               "--no-progress", "--set", "particles.n=400", "--set",
               "scene.placement=lattice", "--set", "time.dt=1.0", "--set", "time.t_end=50"])
    assert rc == 1
    ds = xr.load_dataset(out)
    assert ds.attrs["status"] == "diverged" and ds.attrs["status_step"] == 1
    assert ds.attrs["status_reason"].startswith(("CFL number", "particles left the domain"))
    assert ds.sizes["involved"] > 0
    assert np.isfinite(ds["u"].values).all()
    assert "particles involved" in capsys.readouterr().out


CHECKS = ("cfl_max", "outside_tolerance", "density_error_max", "energy_growth_max",
          "energy_gain_max")


@pytest.mark.parametrize("check, reason, within", [
    # seen (the numerics change the exact step): 1, 5, 6, 6-9
    ("cfl_max", "CFL number", 1),
    ("outside_tolerance", "particles left the domain", 12),
    ("density_error_max", "density error", 12),
    ("energy_growth_max", "kinetic energy blow-up", 12),
    ("energy_gain_max", "mechanical energy gain", 12),
])
def test_each_check_alone_stops_an_unstable_run_and_names_the_particles(check, reason,
                                                                        within):
    """dt = 1 s on the 400-particle spin-down blows up; with the other checks switched
    off (.inf), each check on its own stops it within a few steps and lists the
    particles involved."""
    off = {f"checks.{k}": math.inf for k in CHECKS if k != check}
    # the blown-up state's density error is 0.7-0.9 from step 1 (which, depends on the
    # round-off of the unconverged pressure): the density check alone gets a threshold
    # below that, the others keep their defaults
    if check == "density_error_max":
        off["checks.density_error_max"] = 0.5
    sim = Simulation(_vortex(**{"time.dt": 1.0, "time.t_end": 50.0, "solver.maxiter": 100,
                                **off}))
    st = sim.run(progress=False)
    assert st.status == "diverged" and st.reason.startswith(reason), st.reason
    assert 1 <= st.step <= within
    assert st.particles and all(0 <= i < sim.setup.n for i in st.particles)
    ds = sim.dataset()
    assert list(ds["status_particles"].values) == st.particles
    assert ds.attrs["status_step"] == st.step
    assert ds["snapshot_flag"].values[-1] == SNAP_STOPPED  # finite: kept, and flagged
    assert (ds["snapshot_flag"].values[:-1] == 0).all()


def test_nan_state_is_diverged_and_never_written_as_a_snapshot():
    sim = Simulation(_tiny(**{"time.output_every": 0.002}))
    step = sim.stepper.step

    def stepped(state):
        rep = step(state)
        if state.step == 3:
            state.v = state.v.copy()
            state.v[7, 0] = np.nan
        return rep

    sim.stepper.step = stepped
    st = sim.run(progress=False)
    assert (st.status, st.step, st.particles) == ("diverged", 3, [7])
    assert st.reason == "NaN or Inf in v (1 particles)"
    ds = sim.dataset()
    assert ds.sizes["snapshot"] == 3  # t = 0, 1, 2 steps; the NaN state is not data
    for k in ("x", "y", "u", "v", "p"):
        assert np.isfinite(ds[k].values).all()
    assert ds.attrs["status"] == "diverged" and ds.attrs["status_step"] == 3


def test_repeated_solver_failures_stop_the_run():
    sim = Simulation(_tiny(**{"solver.maxiter": 1, "solver.rtol": 1e-14,
                              "checks.solver_failures_max": 3}))
    st = sim.run(progress=False)
    assert st.status == "failed" and st.step == 3
    assert "3 consecutive steps" in st.reason


def test_a_crash_inside_the_loop_is_recorded_with_its_traceback(tmp_path, capsys):
    cfg_file = tmp_path / "crash.yaml"
    cfg_file.write_text("scene: {name: 'helpers_scenes:CrashingDiagnostics'}\n")
    out = tmp_path / "crash.nc"
    rc = main(["run", str(cfg_file), "-o", str(out), "--no-plots", "--no-progress"])
    assert rc == 1
    ds = xr.load_dataset(out)
    assert ds.attrs["status"] == "failed"
    assert "RuntimeError: injected crash" in ds.attrs["status_reason"]
    assert "Traceback" in ds.attrs["status_traceback"]
    assert len(ds["time"]) == len(ds["mean_x"]) == 3  # t = 0, 0.002, 0.004
    assert "status_traceback" in capsys.readouterr().err


@pytest.mark.parametrize("config, over", [
    # two fluids under gravity with the gravity-consistent walls (image pressure offsets)
    ("stratified_tank.yaml", {"particles.n": 300, "time.dt": 0.004, "time.t_end": 0.1,
                              "time.output_every": 0.04, "scene.density_ratio": 10.0}),
    # the Rayleigh-Taylor scene: a relaxed Poisson-disk start, shifting, two phases
    ("rayleigh_taylor.yaml", {"particles.n": 400, "time.dt": 0.01, "time.t_end": 0.2,
                              "time.output_every": 0.1}),
    # periodic sides (shifted copies) and a moving lid
    ("reference/couette.yaml", {"particles.n": 200, "time.dt": 0.002, "time.t_end": 0.06,
                                "time.output_every": 0.03}),
    # the extrapolated step: its full steps' warm-start history is stepper state too
    ("reference/taylor_green.yaml", {"particles.n": 256, "time.dt": 0.004, "time.t_end": 0.06,
                                     "time.output_every": 0.03, "time.scheme": "richardson"}),
])
def test_two_phase_and_periodic_runs_resume_bit_identically(tmp_path, config, over):
    """Issue 19 item 6: a resume from the previous checkpoint gives the uninterrupted
    run's dataset to the bit for a two-phase run under gravity and for a periodic one."""
    from helpers_scenes import run_and_resume

    cfg = C.load(ROOT / "configs" / config, {**over, "checkpoint.every_steps": 5})
    a, b = run_and_resume(cfg, tmp_path / "run.nc")
    assert _max_difference(a.dataset(), b.dataset()) == 0.0
