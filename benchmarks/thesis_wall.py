"""Wall time of the whole chapter: `sphlab bench configs/studies/thesis.yaml`, measured.

    python benchmarks/thesis_wall.py [--workers 2] [-o out/thesis_wall]     # ~47 min
    python benchmarks/thesis_wall.py --summarise out/thesis2 --wall 2802.8  # no run

Runs the chapter study (the six runs at the chapter's particle counts and dt = 0.001)
in a subprocess on ``--workers`` worker processes and times it as a whole (wall clock of
the `sphlab bench` process, its CPU time and the largest peak resident memory of its
children). With ``--summarise DIR`` it reads a study directory that has already run and
takes the wall time given by ``--wall`` (seconds, e.g. from `/usr/bin/time`). The target
of issue 6 is the whole study in under one hour on two cores.

Results: a table on stdout and benchmarks/results/thesis_wall.nc (one row per run: wall
seconds, steps, median ms per step, solver iterations, status; the study's total wall in
the attributes).
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "configs" / "studies" / "thesis.yaml"
TARGET_SECONDS = 3600.0


def run_study(outdir: Path, workers: int) -> dict[str, float]:
    """Run the study; its wall time, CPU time of the children and their peak RSS."""
    cmd = [sys.executable, "-m", "sphlab.cli", "bench", str(STUDY), "--workers",
           str(workers), "-o", str(outdir)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"sphlab bench exited with {proc.returncode}")
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"wall": wall, "cpu": ru.ru_utime + ru.ru_stime,
            "peak_rss_gib": ru.ru_maxrss / 2**20}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-o", "--outdir", default="out/thesis_wall")
    ap.add_argument("--summarise", metavar="DIR", help="a study directory that has run")
    ap.add_argument("--wall", type=float, help="its measured wall time (s), with --summarise")
    args = ap.parse_args()
    import numpy as np
    import xarray as xr

    if args.summarise:
        if args.wall is None or not args.wall > 0:
            ap.error("--summarise needs --wall SECONDS > 0")
        outdir = Path(args.summarise)
        measured = {"wall": args.wall, "cpu": float("nan"), "peak_rss_gib": float("nan")}
    else:
        outdir = Path(args.outdir)
        if (outdir / "cases").is_dir() and any((outdir / "cases").iterdir()):
            ap.error(f"{outdir} has finished cases (the study would skip them and the "
                     "wall time would mean nothing): give a fresh -o")
        measured = run_study(outdir, args.workers)
    study = xr.open_dataset(outdir / "study.nc").load()
    problems = [str(p) for p in study.problem.values]
    print(f"\nThe chapter study ({STUDY.relative_to(ROOT)}), {args.workers} worker(s), "
          f"cpu_count {os.cpu_count()}")
    print(f"{'run':26s} {'N':>7s} {'steps':>7s} {'wall s':>8s} {'ms/step':>8s} "
          f"{'its':>7s}  status")
    for p in problems:
        r = study.sel(problem=p)
        print(f"{p:26s} {int(r.n_particles):>7,d} {int(r.n_steps):>7,d} "
              f"{float(r.wall_seconds):8.1f} {float(r.median_step_seconds) * 1e3:8.1f} "
              f"{int(r.solver_iterations_median):>3d}/{int(r.solver_iterations_max):<3d}  "
              f"{str(r.status.values)}")
    wall = measured["wall"]
    summed = float(study.wall_seconds.sum())
    met = wall < TARGET_SECONDS and bool(np.all(study.status.values == "ok"))
    print(f"whole study: {wall:.1f} s wall ({wall / 60:.1f} min), runs summed {summed:.1f} s; "
          f"target < {TARGET_SECONDS:.0f} s with every run ok: {'met' if met else 'NOT met'}")
    ds = xr.Dataset(
        {"wall_seconds": ("problem", study.wall_seconds.values),
         "n_steps": ("problem", study.n_steps.values),
         "n_particles": ("problem", study.n_particles.values),
         "median_step_seconds": ("problem", study.median_step_seconds.values),
         "solver_iterations_median": ("problem", study.solver_iterations_median.values),
         "solver_iterations_max": ("problem", study.solver_iterations_max.values),
         "status": ("problem", study.status.values.astype(str))},
        coords={"problem": problems},
        attrs={"title": "sphlab: wall time of the chapter study",
               "study": str(STUDY.relative_to(ROOT)), "workers": args.workers,
               "cpu_count": os.cpu_count() or 0, "study_wall_seconds": wall,
               "study_cpu_seconds": measured["cpu"],
               "children_peak_rss_gib": measured["peak_rss_gib"],
               "runs_summed_seconds": summed, "target_seconds": TARGET_SECONDS,
               "target_met": int(met), "study_dir": str(outdir)})
    from sphlab.output import write_atomic

    print(f"wrote {write_atomic(ds, ROOT / 'benchmarks' / 'results' / 'thesis_wall.nc')}")


if __name__ == "__main__":
    main()
