"""Fault injection in studies (issue 8): a case that crashes, diverges, builds a broken
scene or runs past its time limit is recorded with its reason and the study goes on; a
study killed with SIGKILL resumes where it stopped.

The custom scenes are ``helpers_scenes:...`` (tests/ is on sys.path under pytest; the
benchmark's worker processes are forked from it, the subprocess gets PYTHONPATH).
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import xarray as xr
import yaml

from sphlab import bench

TESTS = Path(__file__).resolve().parent


def _bench(study: Path, out: Path, workers: int = 2) -> int:
    args = argparse.Namespace(study=str(study), output=str(out), workers=workers,
                              scheduler=None, quick=False, vtk=False)
    return bench.main(args)


def _write(tmp: Path, spec: dict) -> Path:
    p = tmp / "study.yaml"
    p.write_text(yaml.safe_dump(spec, sort_keys=False))
    return p


FAULTS = {
    "name": "faults",
    "problems": {
        "fine": {"scene": {"name": "helpers_scenes:TinyBox"}},
        # dt = 2 s for a rotation at 0.18 m/s with dx = 0.1 m: stopped at the first step
        "huge_dt": {"scene": {"name": "helpers_scenes:TinyBox"}, "solver": {"maxiter": 50},
                    "time": {"dt": 2.0, "t_end": 20.0, "output_every": 2.0}},
        "nan": {"scene": {"name": "helpers_scenes:NaNInjector"}},
        "crash": {"scene": {"name": "helpers_scenes:CrashingDiagnostics"}},
        "broken_scene": {"scene": {"name": "helpers_scenes:WrongShape"}},
        "slow": {"scene": {"name": "helpers_scenes:SlowBox", "sleep": 0.25},
                 "time": {"t_end": 1.0}},
    },
    "reference": {"use": "none"},
    "limits": {"case_seconds": 1.5},
}


def test_a_study_records_each_faulty_case_and_goes_on(tmp_path):
    out = tmp_path / "out"
    assert _bench(_write(tmp_path, FAULTS), out) == 0
    ds = xr.load_dataset(out / "study.nc")
    st = ds["status"].to_series()
    why = ds["status_reason"].to_series()
    assert st["fine"] == "ok"
    assert st["huge_dt"] == "diverged" and why["huge_dt"]
    assert st["nan"] == "diverged" and why["nan"].startswith("NaN or Inf")
    assert st["crash"] == "failed" and "RuntimeError: injected crash" in why["crash"]
    assert st["broken_scene"] == "failed" and "initial field 'x' has shape" in why[
        "broken_scene"]
    assert st["slow"] == "failed" and why["slow"].startswith("time limit")

    def case(problem: str) -> xr.Dataset:
        cid = ds["case_id"].sel(problem=problem).item()
        return xr.load_dataset(out / "cases" / f"{cid}.nc")

    big = case("huge_dt")  # the stop: step, particles involved, no NaN passed as data
    assert big.attrs["status_step"] == 1 and big.sizes["involved"] > 0
    nan = case("nan")  # NaN injected after step 3 (t > 0.005 s): caught by step 4's check
    assert nan.attrs["status_step"] == 4 and list(nan["status_particles"].values)
    for run in (big, nan):
        for k in ("x", "y", "u", "v", "p"):
            assert np.isfinite(run[k].values).all(), k
    crash = case("crash")
    assert "Traceback" in crash.attrs["status_traceback"]
    assert crash.sizes["time"] == 3  # what was recorded before the crash is kept


SLOW_STUDY = {
    "name": "killed",
    "problems": {"slow": {"scene": {"name": "helpers_scenes:SlowBox", "sleep": 0.02},
                          "time": {"t_end": 0.06}}},
    "axes": {"scene.omega": [0.1, 0.2, 0.3, 0.4]},
    "reference": {"use": "none"},
}


def test_a_killed_study_resumes_where_it_stopped(tmp_path):
    study = _write(tmp_path, SLOW_STUDY)
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), env.get("PYTHONPATH", "")])
    proc = subprocess.Popen([sys.executable, "-m", "sphlab.cli", "bench", str(study), "-o",
                             str(out), "--workers", "1"], env=env, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        t0 = time.monotonic()
        while not list((out / "cases").glob("*.nc")) if (out / "cases").is_dir() else True:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() - t0 < 120
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)  # the study and its worker, at once
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    done = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("*.nc")}
    assert 1 <= len(done) < 4
    assert not (out / "study.nc").exists()
    assert _bench(study, out, workers=1) == 0
    after = {p.name: p.stat().st_mtime_ns for p in (out / "cases").glob("*.nc")}
    assert len(after) == 4
    assert all(after[k] == v for k, v in done.items())  # finished cases not run again
    ds = xr.load_dataset(out / "study.nc")
    assert (ds["status"].values == "ok").all()
    assert not list((out / "cases").glob(".*.tmp"))
