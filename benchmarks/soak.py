"""Soak: a long run's memory stays flat (no leak per step).

Runs the vortex spin-down (Fickian shifting, AMG-CG) for 10,000 steps of dt = 0.002 s
(t_end = 20 s) at about 2,500 particles, with checkpoints and dataset flushes every
1,000 steps as ``sphlab run`` does, and samples the resident set size (VmRSS from
/proc/self/status) every 250 steps. The records a run keeps on purpose (time series and
snapshots) grow with it; their size is computed from their contents and subtracted:

    unexplained growth = (RSS_end - RSS_start) - (records_end - records_start)

with RSS_start taken after a warm-up that includes the first checkpoint and dataset flush
(step 1,000) plus 250 steps: the first flush loads the netCDF/HDF5 libraries and xarray's
writing machinery once (about 30 MiB, measured: later flushes add nothing), which is not
growth per step. The RSS after 200 steps is reported too. The verdict fails when the
unexplained growth exceeds 3% of RSS_start.

Prints a table and writes benchmarks/results/soak.nc (the RSS curve over steps).

    python benchmarks/soak.py [--quick] [-n 2500] [--steps 10000] [-o benchmarks/results/soak.nc]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

from sphlab import config as C
from sphlab.output import versions, write_atomic
from sphlab.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
EARLY = 200  # steps: solver and caches set up, before the first checkpoint
CKPT_EVERY = 1000
EVERY = 250
WARMUP = CKPT_EVERY + EVERY  # first sample after the first checkpoint and flush
TOLERANCE = 0.03


def rss_bytes() -> int:
    """Resident set size of this process (VmRSS, /proc/self/status)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise RuntimeError("no VmRSS in /proc/self/status")


def peak_rss_bytes() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def records_bytes(sim: Simulation) -> int:
    """Memory held by the run's records: Python floats in lists (object + pointer) and
    the snapshot arrays."""
    per_float = sys.getsizeof(1.0) + 8
    n = sum(len(v) for v in sim.records.values()) + sum(len(v) for v in
                                                        sim.diag_records.values())
    snaps = sum(a.nbytes for s in sim.snapshots for a in s.values())
    lists = sum(sys.getsizeof(v) for v in sim.records.values())
    return n * per_float + snaps + lists


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--output", default=str(ROOT / "benchmarks/results/soak.nc"))
    ap.add_argument("--quick", action="store_true", help="1,000 particles, 2,000 steps")
    ap.add_argument("-n", type=int, default=None, help="particles (default 2500)")
    ap.add_argument("--steps", type=int, default=None, help="steps (default 10000)")
    args = ap.parse_args(argv)
    n = args.n or (1000 if args.quick else 2500)
    steps = args.steps or (2000 if args.quick else 10000)
    dt = 0.002
    cfg = C.load(ROOT / "configs/vortex_spindown.yaml",
                 {"particles.n": n, "time.dt": dt, "time.t_end": steps * dt,
                  "time.output_every": 0.5, "checkpoint.every_steps": CKPT_EVERY,
                  "checkpoint.every_minutes": 0})
    sim = Simulation(cfg)
    samples: list[tuple[int, float, int, int]] = []  # step, wall, rss, records
    t0 = time.perf_counter()
    step = sim.stepper.step

    def watched(state):
        rep = step(state)
        k = state.step
        if k in (1, EARLY) or k % EVERY == 0:
            samples.append((k, time.perf_counter() - t0, rss_bytes(), records_bytes(sim)))
        return rep

    sim.stepper.step = watched
    samples.append((0, 0.0, rss_bytes(), records_bytes(sim)))
    with tempfile.TemporaryDirectory() as d:
        status = sim.run(progress=False, output=Path(d) / "soak_run.nc")
    if samples[-1][0] != sim.state.step:
        samples.append((sim.state.step, time.perf_counter() - t0, rss_bytes(),
                        records_bytes(sim)))
    wall = time.perf_counter() - t0
    k, w, rss, rec = (np.array(c) for c in zip(*samples, strict=True))
    ie = int(np.flatnonzero(k == EARLY)[0]) if np.any(k == EARLY) else 0
    i0 = int(np.flatnonzero(k == WARMUP)[0]) if np.any(k == WARMUP) else ie
    rss0, rss1 = int(rss[i0]), int(rss[-1])
    rec0, rec1 = int(rec[i0]), int(rec[-1])
    growth = rss1 - rss0
    unexplained = growth - (rec1 - rec0)
    frac = unexplained / rss0
    verdict = "ok" if frac <= TOLERANCE and status.status == "ok" else "FAIL"
    ms = float(np.median(np.asarray(sim.records["step_seconds"][1:]))) * 1e3
    mib = 1.0 / 2**20
    print(f"soak: vortex spin-down, {sim.setup.n} particles, {sim.state.step} steps of "
          f"dt = {dt} s (t = {sim.state.t:.4g} s), status {status.status}, "
          f"{wall:.0f} s wall, median step {ms:.1f} ms, "
          f"{len(sim.snapshots)} snapshots, checkpoints every 1000 steps")
    print(f"{'':28s} {'RSS MiB':>9s} {'records MiB':>12s}")
    for label, j in (("start", 0), ("early", ie), ("after 1st checkpoint", i0),
                     ("end", len(k) - 1)):
        name = f"{label} (step {k[j]})"
        print(f"{name:28s} {rss[j] * mib:9.1f} {rec[j] * mib:12.2f}")
    name = f"growth since step {k[i0]}"
    print(f"{name:28s} {growth * mib:9.2f} {(rec1 - rec0) * mib:12.2f}")
    print(f"unexplained growth {unexplained * mib:.2f} MiB = {100 * frac:.2f}% of RSS "
          f"(tolerance {100 * TOLERANCE:.0f}%); peak RSS {peak_rss_bytes() * mib:.1f} MiB: "
          f"{verdict}")
    ds = xr.Dataset(
        {"rss": ("sample", rss.astype(float) * mib, {"units": "MiB",
                                                     "long_name": "resident set size"}),
         "records": ("sample", rec.astype(float) * mib,
                     {"units": "MiB", "long_name": "memory held by the run's records"}),
         "wall": ("sample", w.astype(float), {"units": "s", "long_name": "wall time"})},
        coords={"step": ("sample", k.astype(np.int64), {"units": "1",
                                                        "long_name": "time step"})},
        attrs={"title": "sphlab soak: memory over a long run", "n_particles": sim.setup.n,
               "n_steps": int(sim.state.step), "dt": dt, "status": status.status,
               "rss_start_mib": rss0 * mib, "rss_end_mib": rss1 * mib,
               "baseline_step": int(k[i0]), "rss_early_mib": float(rss[ie]) * mib,
               "records_growth_mib": (rec1 - rec0) * mib,
               "unexplained_growth_mib": unexplained * mib,
               "unexplained_growth_fraction": frac, "tolerance": TOLERANCE,
               "verdict": verdict, "wall_seconds": wall, "median_step_ms": ms,
               "peak_rss_mib": peak_rss_bytes() * mib,
               **versions()})
    write_atomic(ds, args.output)
    print(f"wrote {args.output}")
    return 0 if verdict == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(main())
