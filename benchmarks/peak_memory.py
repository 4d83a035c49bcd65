"""Peak memory of a run at large N, and which phase of the step sets it (issue 15, item 3).

    python benchmarks/peak_memory.py                       # 10^6 particles, lattice, 4 steps
    python benchmarks/peak_memory.py --sizes 64000,256000,1000000 --steps 4
    python benchmarks/peak_memory.py --placement poisson_disk   # the configs' start (cached)
    python benchmarks/peak_memory.py --build pyamg   # the hierarchy by pyamg.ruge_stuben_solver

One fresh process per particle count runs the vortex spin-down of
``configs/vortex_spindown.yaml`` (pyamg_rs, forward/backward sweeps: the configs' solver;
dt at the chapter's CFL number, as ``benchmarks/step_cost.py --part scaling``) through
the stepper for ``--steps`` steps. The process's resident memory is read around each
phase of the step (the neighbour search and geometry, the PPE assembly, the AMG
hierarchy build, the solve, the rest): the current RSS before and after the phase
(``/proc/self/statm``) and the peak RSS so far (``getrusage``), so the phase that raised
the peak is named. Memory allocated inside compiled (numba) code is counted too, which
tracemalloc would miss.

Reported: the run's peak RSS (the scene built and the steps taken, one of them, ``--rebuild-at``,
rebuilding the AMG hierarchy as the solver's adaptive rule does), the RSS after the
scene was built, the steady RSS between steps, each phase's rise of the peak, pairs and
PPE entries; a table on stdout and ``benchmarks/results/peak_memory[_poisson_disk].nc``.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
N_CHAPTER = 14273
PAGE = os.sysconf("SC_PAGE_SIZE")
GiB = 2.0**30


def rss_now() -> int:
    """Current resident set size of this process, bytes."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * PAGE


def rss_peak() -> int:
    """Peak resident set size of this process so far, bytes."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


class Phases:
    """Wraps callables to record the RSS around each call, by phase name."""

    def __init__(self) -> None:
        self.step = -1
        self.rows: list[dict] = []

    def wrap(self, owner, attr: str, name: str) -> None:
        fn = getattr(owner, attr)

        def wrapped(*args, **kwargs):
            before, peak0 = rss_now(), rss_peak()
            try:
                return fn(*args, **kwargs)
            finally:
                self.rows.append({"step": self.step, "phase": name, "before": before,
                                  "after": rss_now(), "peak_before": peak0,
                                  "peak_after": rss_peak()})

        setattr(owner, attr, wrapped)


#: the configs' solver section (configs/vortex_spindown.yaml: pyamg_rs, forward/backward
#: sweeps, theta 0.05, max_coarse 300 since session 11)
SOLVER = {"name": "pyamg_rs", "rtol": 1.0e-8, "sweep": "forward_backward", "theta": 0.05,
          "max_coarse": 300}


def child(n: int, steps: int, placement: str, rebuild_at: int = -1,
          build: str = "lean") -> dict:
    from sphlab_plugins import solvers as S

    import sphlab.operators as op
    from sphlab import stepper as stepper_mod
    from sphlab.config import resolve
    from sphlab.simulation import Simulation

    rss_start = rss_now()
    cfg = resolve({"scene": {"name": "vortex_spindown", "placement": placement},
                   "solver": {**SOLVER, "build": build}},
                  {"particles.n": n, "time.t_end": 100.0,
                   "time.dt": 1e-3 * float(np.sqrt(N_CHAPTER / n))})
    t0 = time.perf_counter()
    sim = Simulation(cfg)
    build_s = time.perf_counter() - t0
    st = sim.stepper
    rss_built, peak_built = rss_now(), rss_peak()
    ph = Phases()
    ph.wrap(st.plist, "update", "neighbours")
    ph.wrap(op, "assemble_ppe", "assembly")
    ph.wrap(S.PyAMGRugeStuben, "_rebuild", "hierarchy")
    ph.wrap(S.PyAMGRugeStuben, "_run", "solve")
    steady = []
    for k in range(steps):
        ph.step = k
        if k == rebuild_at:  # what the adaptive rule does when convergence degrades
            st.solver._stale = True
        before, peak0 = rss_now(), rss_peak()
        st.step(sim.state)
        ph.rows.append({"step": k, "phase": "step", "before": before, "after": rss_now(),
                        "peak_before": peak0, "peak_after": rss_peak()})
        steady.append(rss_now())
    del stepper_mod
    return {"n": int(sim.setup.n), "pairs": int(st.plist.n_pairs),
            "nnz": int(st.plist.n_nz), "build_seconds": build_s,
            "rss_start": rss_start, "rss_built": rss_built, "peak_built": peak_built,
            "steady": steady, "peak": rss_peak(), "rows": ph.rows,
            "pair_index_dtype": str(st.plist.a.dtype)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="1000000")
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--placement", choices=("lattice", "poisson_disk"), default="lattice")
    ap.add_argument("--child", type=int)
    ap.add_argument("--tag", default="", help="suffix of the result file")
    ap.add_argument("--build", choices=("lean", "pyamg"), default="lean",
                    help="the solver's hierarchy build (lean: plugins/amg_setup.py, the "
                         "default; pyamg: pyamg.ruge_stuben_solver itself, as before)")
    ap.add_argument("--rebuild-at", type=int, default=2,
                    help="step at which the hierarchy is rebuilt (as the adaptive rule "
                         "does when a solve converges slowly; -1: never forced)")
    args = ap.parse_args()
    if args.child is not None:
        print(json.dumps(child(args.child, args.steps, args.placement, args.rebuild_at,
                               args.build)))
        return
    out = []
    for n in [int(s) for s in args.sizes.split(",")]:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(n),
               "--steps", str(args.steps), "--placement", args.placement,
               "--rebuild-at", str(args.rebuild_at), "--build", args.build]
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE.parent)
        if r.returncode != 0:
            print(r.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"child N={n} failed")
        d = json.loads(r.stdout.strip().splitlines()[-1])
        out.append(d)
        print(f"\nN = {d['n']:,} ({args.placement}): {d['pairs']:,} candidate pairs, "
              f"{d['nnz']:,} PPE entries, pair indices {d['pair_index_dtype']}")
        print(f"  RSS: start {d['rss_start'] / GiB:.2f}, scene built {d['rss_built'] / GiB:.2f}"
              f" (peak {d['peak_built'] / GiB:.2f}), between steps "
              + " / ".join(f"{s / GiB:.2f}" for s in d["steady"])
              + f"; run peak {d['peak'] / GiB:.2f} GiB")
        print(f"  {'step':>4s} {'phase':>11s} {'RSS before':>11s} {'after':>7s} "
              f"{'peak after':>11s} {'peak rise':>10s}")
        for row in d["rows"]:
            rise = row["peak_after"] - row["peak_before"]
            print(f"  {row['step']:>4d} {row['phase']:>11s} {row['before'] / GiB:11.3f} "
                  f"{row['after'] / GiB:7.3f} {row['peak_after'] / GiB:11.3f} "
                  f"{rise / GiB:10.3f}")
    import xarray as xr

    from sphlab.output import write_atomic

    n = np.array([d["n"] for d in out])
    ds = xr.Dataset(coords={"n": n}, attrs={
        "title": "sphlab peak memory (benchmarks/peak_memory.py)",
        "placement": args.placement, "steps": args.steps,
        "solver": json.dumps({**SOLVER, "build": args.build}),
        "rows": json.dumps([d["rows"] for d in out])})
    ds["peak_rss_bytes"] = ("n", [d["peak"] for d in out], {"units": "bytes"})
    ds["built_rss_bytes"] = ("n", [d["rss_built"] for d in out], {"units": "bytes"})
    ds["steady_rss_bytes"] = ("n", [d["steady"][-1] for d in out], {
        "units": "bytes", "long_name": "RSS after the last step"})
    ds["pairs"] = ("n", [d["pairs"] for d in out], {"units": "1"})
    ds["ppe_nnz"] = ("n", [d["nnz"] for d in out], {"units": "1"})
    for phase in ("neighbours", "assembly", "hierarchy", "solve"):
        ds[f"peak_rise_{phase}_bytes"] = ("n", [sum(
            r["peak_after"] - r["peak_before"] for r in d["rows"] if r["phase"] == phase)
            for d in out], {"units": "bytes"})
    stem = "peak_memory" + ("_poisson_disk" if args.placement != "lattice" else "") + args.tag
    print(f"wrote {write_atomic(ds, RESULTS / f'{stem}.nc')}")


if __name__ == "__main__":
    main()
