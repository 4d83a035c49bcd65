"""Whole steps of the spin-down's Poisson-disk start with solver variants in alternation.

    python benchmarks/amg_alternate.py --solvers pyamg_rs_fb,pyamg_rs_fb_theta0.05_mc300 \\
        --sizes 4000,16000,64000,256000 --rounds 2
    python benchmarks/amg_alternate.py --sizes 1000000 --rounds 1 --steps 5 --warmup 2

``step_cost.py --part scaling`` runs one solver over all sizes, then the next: on a shared
machine whose speed changes by 30-60 % within minutes its two tables are not comparable
size by size. Here every (size, round) runs ``step_cost.py --child N --solver S`` for each
solver in turn (a fresh process each, the same Poisson-disk start, dt at the chapter's CFL
number, 8 steps after 3 by default), so neighbouring children share the machine's state.
Reported per size and solver: the median CPU ms a step over the rounds' medians, the
mean wall solve and set-up ms a step, AMG-CG iterations warm (the run's mean) and from
zero (a fresh hierarchy on the last step's system), the load average around each child.
Results: ``benchmarks/results/amg_alternate.nc`` (``--stem``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def run_child(n: int, solver: str, steps: int, warmup: int) -> dict:
    cmd = [sys.executable, str(HERE / "step_cost.py"), "--child", str(n), "--steps",
           str(steps), "--warmup", str(warmup), "--solver", solver, "--placement",
           "poisson_disk"]
    load0 = os.getloadavg()[0]
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE.parent)
    if r.returncode:
        print(r.stderr[-3000:], file=sys.stderr)
        raise SystemExit(f"child N={n} {solver} failed")
    d = json.loads(r.stdout.strip().splitlines()[-1])
    d["load"] = (load0, os.getloadavg()[0])
    return d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--solvers", default="pyamg_rs_fb,pyamg_rs_fb_theta0.05_mc300")
    ap.add_argument("--sizes", default="4000,16000,64000,256000")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--stem", default="amg_alternate")
    a = ap.parse_args()
    solvers = a.solvers.split(",")
    sizes = [int(s) for s in a.sizes.split(",")]
    res: dict[tuple[int, str], list[dict]] = {}
    for n in sizes:
        for r in range(a.rounds):
            order = solvers if r % 2 == 0 else solvers[::-1]
            for s in order:
                d = run_child(n, s, a.steps, a.warmup)
                res.setdefault((n, s), []).append(d)
                print(f"  N={d['n']:>9,d} round {r} {s:<32s} cpu {np.median(d['cpu']) * 1e3:8.1f}"
                      f" ms (solve {np.mean([p['solve'] for p in d['phases']]) * 1e3:7.1f}), "
                      f"its {np.mean(d['iterations']):.1f} / {d['cold']['amg']}, "
                      f"load {d['load'][0]:.1f}-{d['load'][1]:.1f}", flush=True)
    import xarray as xr

    ns = [res[n, solvers[0]][0]["n"] for n in sizes]
    f = {k: np.full((len(solvers), len(sizes)), np.nan) for k in (
        "cpu_median", "cpu_rounds_min", "solve_mean", "setup_mean", "its_warm", "its_zero",
        "load")}
    for i, s in enumerate(solvers):
        for j, n in enumerate(sizes):
            ds_ = res[n, s]
            meds = [np.median(d["cpu"]) for d in ds_]
            f["cpu_median"][i, j] = np.median(meds)
            f["cpu_rounds_min"][i, j] = np.min(meds)
            f["solve_mean"][i, j] = np.mean([p["solve"] for d in ds_ for p in d["phases"]])
            f["setup_mean"][i, j] = np.mean([p["setup"] for d in ds_ for p in d["phases"]])
            f["its_warm"][i, j] = np.mean([np.mean(d["iterations"]) for d in ds_])
            f["its_zero"][i, j] = np.mean([d["cold"]["amg"] for d in ds_])
            f["load"][i, j] = np.mean([np.mean(d["load"]) for d in ds_])
    print(f"\n{'solver':<32s} " + " ".join(f"{n:>30,d}" for n in ns))
    print(f"{'':<32s} " + " ".join(f"{'cpu ms (solve) its warm/zero':>30s}" for _ in ns))
    for i, s in enumerate(solvers):
        cells = [f"{f['cpu_median'][i, j] * 1e3:.1f} ({f['solve_mean'][i, j] * 1e3:.1f}) "
                 f"{f['its_warm'][i, j]:.1f}/{f['its_zero'][i, j]:g}" for j in range(len(ns))]
        print(f"{s:<32s} " + " ".join(f"{c:>30s}" for c in cells))
    for i, s in enumerate(solvers[1:], 1):
        print(f"{s} / {solvers[0]}, CPU a step: " + " ".join(
            f"{f['cpu_median'][i, j] / f['cpu_median'][0, j]:.3f}" for j in range(len(ns))))
    ds = xr.Dataset({k: (("solver", "n"), v, {"units": "s" if k[:3] in ("cpu", "sol", "set")
                                                   else "1"}) for k, v in f.items()},
                    coords={"solver": solvers, "n": ns},
                    attrs={"title": "spin-down steps, solver variants alternated "
                                    "(benchmarks/amg_alternate.py)",
                           "placement": "poisson_disk (spatial order)", "rounds": a.rounds,
                           "steps": a.steps, "warmup": a.warmup,
                           "machine": f"{os.cpu_count()} CPUs, shared",
                           "note": "cpu_median: the median over rounds of each child's "
                                   "median CPU a step; solve/setup: mean wall a step"})
    path = HERE / "results" / f"{a.stem}.nc"
    ds.to_netcdf(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
