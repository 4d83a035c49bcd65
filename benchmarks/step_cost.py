"""Cost of one projection step: the chapter's resolution, scaling to 10^6 particles, memory.

    python benchmarks/step_cost.py                  # everything (about 15 min on 2 cores)
    python benchmarks/step_cost.py --quick          # smaller sizes, fewer repeats
    python benchmarks/step_cost.py --part compare   # only the 14,273-particle comparison
    python benchmarks/step_cost.py --part fast_flows                 # issue 15's two runs
    python benchmarks/step_cost.py --part fast_flows --threads 1 --skins 0.2,0.3,0.45,0.6
    python benchmarks/step_cost.py --part fast_flows --threads 1 --engines pyamg,numba

Part ``compare``: the vortex spin-down at 14,273 particles (lattice placement, cubic
spline, h/dx 1.3, cleary_monaghan, rtol 1e-8, no-slip ghost walls, dt 0.001): the sphlab
step with pyamg_rs and forward/backward sweeps (the configs' solver; pair loops compiled by
numba when installed, and the same step on the numpy pair loops), pyamg_rs symmetric,
pyamg_cg with and without a filtered hierarchy, and the straightforward step of
benchmarks/baseline_step.py, stepped in turn in
one process (so machine noise hits all of them alike). Reported: median and mean wall
time per step, median CPU time (time.process_time: what the step costs when it gets a
core; the machine is shared by other processes), the split per phase, the ratio to the
baseline. The baseline runs with one BLAS thread like the sphlab step; one extra
baseline step with the default BLAS threading shows what the threads alone cost.

Part ``scaling``: one subprocess per particle count (4,000 ... 1,000,000), dt scaled
with dx so that the CFL number is the chapter's (0.015) at every N: mean and
median time per step over a few steps after warm-up (neighbour searches included: the
mean is the amortised cost), the pressure-solve iterations warm-started as in a run and
from zero (AMG-CG and Jacobi-CG on the same matrix, for contrast), the peak resident
memory of the process (resource.getrusage), the split per phase, and the fitted exponent
of time ~ N^k (``--solver``, default pyamg_rs_fb). ``--placement poisson_disk`` starts
from the configs' relaxed Poisson-disk sample instead of the lattice (issue 15's
measurement: the PPE of a disordered start is harder for AMG; the sample is cached, its
first build at 10^6 particles takes about 40 minutes).

Part ``fast_flows`` (issue 15): the two runs as a user runs them, through
``Simulation.run`` (checks and records included): ``configs/vortex_spindown.yaml --set
particles.n=14273`` (Poisson-disk start) and ``configs/reference/taylor_green.yaml --set
particles.n=14400 --set time.dt=8.68e-4`` (U = 1, CFL 0.1), for each thread count
(``numerics.threads``, ``--threads``) and Verlet skin (``--skins``, units of h), in
blocks of steps taken in turn; 40 steps each after 5 of warm-up by default (``--engines
pyamg,numba``: the solver's pyamg path and its compiled solve side by side;
``--smoothers gauss_seidel,jacobi``: its Gauss-Seidel and damped-Jacobi smoothers;
``--builds lean,pyamg``: its hierarchy built by plugins/amg_setup.py or by pyamg). Reported:
median and mean wall, median and mean CPU per step, the split (neighbours, operators,
setup, solve, rest: the step less those, i.e. shifting, predictor, corrector, the
initial guess; loop: the run loop between steps, checks and records), searches, CG
iterations, the load average, and PySPH's published figures for the same Taylor-Green
(the anchor).

Results: a table on stdout and benchmarks/results/step_cost_<parts>.nc (xarray):
step_cost_compare.nc, step_cost_scaling_<solver>.nc, step_cost_fast_flows.nc
(step_cost_fast_flows_skins.nc with several skins).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
N_CHAPTER = 14273
PHASES = ("neighbours", "operators", "setup", "solve", "rest")
VARIANTS = {
    "pyamg_rs_fb": {"name": "pyamg_rs", "sweep": "forward_backward"},  # configs/*.yaml
    # the same on pyamg's path (SciPy's CG; the default engine is the compiled solve)
    "pyamg_rs_fb_pyamg": {"name": "pyamg_rs", "sweep": "forward_backward",
                          "engine": "pyamg"},
    "pyamg_cg": {"name": "pyamg_cg"},
    "pyamg_cg_drop0.1": {"name": "pyamg_cg", "hierarchy_drop": 0.1},
    "pyamg_rs": {"name": "pyamg_rs"},
    "pyamg_rs_fb_numpy": {"name": "pyamg_rs", "sweep": "forward_backward"},
    # before session 8: the first pass of the C/F splitting only
    "pyamg_rs_fb_first_pass": {"name": "pyamg_rs", "sweep": "forward_backward",
                               "second_pass": False},
    # the W-cycle (symmetric: CG takes it; the compiled solve runs it)
    "pyamg_rs_fb_W": {"name": "pyamg_rs", "sweep": "forward_backward", "cycle": "W"},
    # damped-Jacobi smoothing (session 10: rows in parallel with threads)
    "pyamg_rs_fb_jacobi": {"name": "pyamg_rs", "sweep": "forward_backward",
                           "smoother": "jacobi"},
    # the F-cycle (flat iterations on Poisson-disk starts; not symmetric: GMRES)
    "pyamg_rs_fb_F_gmres": {"name": "pyamg_rs", "sweep": "forward_backward", "cycle": "F",
                            "accel": "gmres"},
    # session 11: a lower strength threshold (more strong connections: coarser levels,
    # interpolation from more C points), alone and with a coarsest level of <= 300 rows
    "pyamg_rs_fb_theta0.05": {"name": "pyamg_rs", "sweep": "forward_backward",
                              "theta": 0.05},
    "pyamg_rs_fb_theta0.05_mc300": {"name": "pyamg_rs", "sweep": "forward_backward",
                                    "theta": 0.05, "max_coarse": 300},
    "pyamg_rs_fb_theta0.1": {"name": "pyamg_rs", "sweep": "forward_backward",
                             "theta": 0.1},
    # the chapter configs' solver before session 11 (pyamg's theta and max_coarse), for
    # --solvers comparisons: a variant's keywords are set on the configs' solver, which
    # since session 11 is pyamg_rs_fb_theta0.05_mc300, so pyamg_rs_fb alone is that now
    "pyamg_rs_fb_theta0.25": {"name": "pyamg_rs", "sweep": "forward_backward",
                              "theta": 0.25, "max_coarse": 10},
}
#: numerics of a variant other than the defaults (pair_backend auto: numba when installed)
NUMERICS = {"pyamg_rs_fb_numpy": {"pair_backend": "numpy"}}


def _simulation(n: int, solver: dict, dt: float = 1e-3, t_end: float = 100.0,
                numerics: dict | None = None, placement: str = "lattice"):
    from sphlab.config import resolve
    from sphlab.simulation import Simulation

    cfg = resolve({"scene": {"name": "vortex_spindown", "placement": placement},
                   "solver": dict(solver), "numerics": dict(numerics or {})},
                  {"particles.n": n, "time.t_end": t_end, "time.dt": dt})
    return Simulation(cfg)


def cfl_dt(n: int) -> float:
    """dt at the CFL number of the chapter's spin-down (dt 0.001 at 14,273 particles):
    dt ~ dx ~ N^(-1/2), so particles move the same fraction of h per step at every N."""
    return 1e-3 * float(np.sqrt(N_CHAPTER / n))


def _phases(rep) -> dict[str, float]:
    ph = {"neighbours": rep.neighbour_seconds, "operators": rep.operator_seconds,
          "setup": rep.setup_seconds, "solve": rep.solver_seconds}
    ph["rest"] = max(rep.step_seconds - sum(ph.values()), 0.0)
    return ph


# --------------------------------------------------------------------------- compare
def compare(repeats: int, warmup: int = 5) -> dict:
    """Interleaved steps of each variant and of the baseline at the chapter's size."""
    from baseline_step import from_setup

    from sphlab.stepper import blas_threads

    sims = {k: _simulation(N_CHAPTER, v, numerics=NUMERICS.get(k)) for k, v in VARIANTS.items()}
    setup = next(iter(sims.values())).setup
    base = from_setup(setup, next(iter(sims.values())).h, 1e-3)
    bstate = [setup.x.copy(), setup.v.copy(), np.zeros(setup.n)]
    rows: dict[str, list] = {k: [] for k in (*VARIANTS, "baseline")}

    def base_step():
        c0 = time.process_time()
        with blas_threads(1):
            bstate[0], bstate[1], bstate[2], its = base.step(*bstate)
        cpu = time.process_time() - c0
        t = base.timings
        ph = {"neighbours": t["neighbours"], "operators": t["operators"],
              "setup": t["setup"], "solve": t["solve"]}
        ph["rest"] = max(t["step"] - sum(ph.values()), 0.0)
        return t["step"], cpu, ph, its

    for k in range(warmup + repeats):
        for name, sim in sims.items():
            c0 = time.process_time()
            rep = sim.stepper.step(sim.state)
            cpu = time.process_time() - c0
            if k >= warmup:
                rows[name].append((rep.step_seconds, cpu, _phases(rep), rep.solver_iterations))
        out = base_step()
        if k >= warmup:
            rows["baseline"].append(out)
    # the baseline as written, with the default BLAS threads (slow on a busy machine)
    t0 = time.perf_counter()
    bstate[0], bstate[1], bstate[2], _ = base.step(*bstate)
    default_threads = time.perf_counter() - t0
    res = {}
    for name, r in rows.items():
        wall = np.array([a[0] for a in r])
        res[name] = {
            "median_wall": float(np.median(wall)), "mean_wall": float(np.mean(wall)),
            "median_cpu": float(np.median([a[1] for a in r])),
            "mean_cpu": float(np.mean([a[1] for a in r])),
            "phases_median": {p: float(np.median([a[2][p] for a in r])) for p in PHASES},
            "phases_mean": {p: float(np.mean([a[2][p] for a in r])) for p in PHASES},
            "iterations": float(np.mean([a[3] for a in r])),
        }
    res["baseline_default_threads_one_step"] = default_threads
    res["searches"] = {k: int(s.stepper.plist.n_builds) for k, s in sims.items()}
    res["hierarchies"] = {k: int(getattr(s.solver, "n_builds", -1)) for k, s in sims.items()}
    res["steps"] = warmup + repeats
    res["backends"] = {k: s.stepper.plist.backend for k, s in sims.items()}
    return res


# --------------------------------------------------------------------------- fast flows
#: the two runs of issue 15 as a user runs them (sphlab run CONFIG --set ...)
FAST_FLOWS = {
    "spin_down": ("configs/vortex_spindown.yaml", ["particles.n=14273"]),
    "taylor_green": ("configs/reference/taylor_green.yaml",
                     ["particles.n=14400", "time.dt=8.68e-4"]),
}
#: further runs ``--runs`` can add (the chapter study's longest job, session 8)
EXTRA_RUNS = {"tank": ("configs/kelvin_helmholtz.yaml", [])}
#: the published anchor: PySPH on the same Taylor-Green case (ms per step; issue 15)
PYSPH_MS = {"ISPH serial": 144.0, "ISPH OpenMP": (120.0, 131.0),
            "SISPH serial": 107.0, "SISPH OpenMP": (60.0, 62.0)}
FAST_PHASES = (*PHASES, "loop")


def fast_flows(threads: list[int], skins: list[float], steps: int, block: int,
               warmup: int, engines: list[str] | None = None,
               smoothers: list[str] | None = None, unordered: bool = False,
               solvers: list[str] | None = None, runs: list[str] | None = None,
               builds: list[str] | None = None) -> dict:
    """Both runs of issue 15 through ``Simulation.run`` (the loop a user runs: checks,
    records) for every thread count and skin, in blocks of ``block`` steps taken in turn
    (machine noise hits every variant alike). Per step: wall and CPU time, the phases the
    step times (neighbours, operators, setup, solve, rest: the remainder of the step,
    e.g. shifting, predictor, corrector) and ``loop``, the run loop between two steps
    (checks, records, snapshots). ``engines``: the solver's ``engine`` values to run
    side by side (``pyamg``: pyamg's cycle under SciPy's CG; ``numba``: the compiled
    solve; None: the configs' own, ``auto``); ``smoothers``: the solver's ``smoother``
    values side by side (``gauss_seidel``, the configs'; ``jacobi``); ``unordered``: the
    spin-down's Poisson-disk start in the sampler's order (before session 10);
    ``solvers``: names of ``VARIANTS`` (``pyamg_rs`` ones) whose keywords are set on the
    configs' solver, side by side; ``runs``: names of ``FAST_FLOWS`` or ``EXTRA_RUNS``
    (default: the two of ``FAST_FLOWS``); ``builds``: the solver's ``build`` values side
    by side (``lean``, the default; ``pyamg``: pyamg.ruge_stuben_solver)."""
    from sphlab import placement as P
    from sphlab.config import load, parse_set
    from sphlab.simulation import Simulation

    P.SPATIAL_ORDER = not unordered
    sims, rows, marks_by = {}, {}, {}
    table = FAST_FLOWS | EXTRA_RUNS
    for run, (path, sets) in ((r, table[r]) for r in (runs or FAST_FLOWS)):
        for t, skin, engine, smoother, sv, bd in (
                (t, k, e, m, v, b) for t in threads for k in skins
                for e in (engines or [None]) for m in (smoothers or [None])
                for v in (solvers or [None]) for b in (builds or [None])):
            extra = [] if engine is None else [f"solver.engine={engine}"]
            if smoother is not None:
                extra.append(f"solver.smoother={smoother}")
            if bd is not None:
                extra.append(f"solver.build={bd}")
            if sv is not None:
                if VARIANTS[sv]["name"] != "pyamg_rs":
                    raise SystemExit(f"--solvers {sv}: the runs' solver is pyamg_rs")
                extra += [f"solver.{k}={v}" for k, v in VARIANTS[sv].items() if k != "name"]
            cfg = load(HERE.parent / path,
                       parse_set([*sets, f"numerics.threads={t}", *extra]))
            sim = Simulation(cfg)
            st = sim.stepper
            if skin != st.num.neighbour_skin:
                st.num.neighbour_skin = skin
                st.plist.skin = skin * st.h
                st.plist.x_build = None  # search again with this skin
            key = f"{run}/threads={t}/skin={skin:g}" + (
                "" if engine is None else f"/engine={engine}") + (
                "" if smoother is None else f"/smoother={smoother}") + (
                "" if sv is None else f"/solver={sv}") + (
                "" if bd is None else f"/build={bd}")
            sims[key] = sim
            rows[key] = []
            orig = st.step
            marks = marks_by[key] = {"exit": None}

            def step(state, orig=orig, rows=rows[key], marks=marks, st=st):
                w0, c0 = time.perf_counter(), time.process_time()
                loop = (None if marks["exit"] is None else
                        (w0 - marks["exit"][0], c0 - marks["exit"][1]))
                nb = st.plist.n_builds
                rep = orig(state)
                w1, c1 = time.perf_counter(), time.process_time()
                marks["exit"] = (w1, c1)
                rows.append({"wall": w1 - w0, "cpu": c1 - c0, **_phases(rep),
                             "loop": loop, "searched": st.plist.n_builds > nb,
                             "its": rep.solver_iterations})
                return rep

            st.step = step
    load0 = os.getloadavg()
    done = 0
    while done < warmup + steps:
        k = min(block, warmup + steps - done) if done >= warmup else warmup
        for key, sim in sims.items():
            marks_by[key]["exit"] = None  # the gap between blocks is not the loop's
            sim.cfg.time.t_end = float(sim.state.t) + k * float(sim.stepper.dt)
            sim.run(progress=False)
            assert sim.status.status == "ok", sim.status
        done += k
    res = {"load_before": load0, "load_after": os.getloadavg(), "variants": {},
           "spatial_order": int(P.SPATIAL_ORDER)}
    for key, r in rows.items():
        r = [x for x in r[warmup:]]
        loop = [x["loop"] for x in r if x["loop"] is not None]
        res["variants"][key] = {
            "steps": len(r), "searches": int(sum(x["searched"] for x in r)),
            "median_wall": float(np.median([x["wall"] for x in r])),
            "mean_wall": float(np.mean([x["wall"] for x in r])),
            "median_cpu": float(np.median([x["cpu"] for x in r])),
            "mean_cpu": float(np.mean([x["cpu"] for x in r])),
            "phases_median": {p: float(np.median([x[p] for x in r])) for p in PHASES}
            | {"loop": float(np.median([w for w, _ in loop]))},
            "phases_mean": {p: float(np.mean([x[p] for x in r])) for p in PHASES}
            | {"loop": float(np.mean([w for w, _ in loop]))},
            "loop_cpu_median": float(np.median([c for _, c in loop])),
            "iterations": float(np.mean([x["its"] for x in r])),
            "threads": int(sims[key].stepper.threads),
            "search": sims[key].stepper.plist.search,
            "backend": sims[key].stepper.plist.backend,
            "engine": getattr(sims[key].solver, "engine_used", "pyamg"),
            "n": int(sims[key].setup.n),
        }
    return res


def report_fast_flows(ff: dict, stem: str = "step_cost_fast_flows") -> None:
    import xarray as xr

    from sphlab.output import write_atomic

    names = list(ff["variants"])
    print(f"\nIssue 15's runs through Simulation.run ({ff['variants'][names[0]]['steps']} "
          f"steps each after warm-up, blocks in turn); ms; load average "
          f"{ff['load_before'][0]:.2f} before, {ff['load_after'][0]:.2f} after")
    print(f"{'run':52s} {'median':>7s} {'mean':>7s} {'cpu':>7s} {'cpu mean':>8s} "
          + " ".join(f"{p:>10s}" for p in FAST_PHASES) + "  searches  its")
    for k in names:
        r = ff["variants"][k]
        print(f"{k:52s} {r['median_wall'] * 1e3:7.1f} {r['mean_wall'] * 1e3:7.1f} "
              f"{r['median_cpu'] * 1e3:7.1f} {r['mean_cpu'] * 1e3:8.1f} "
              + " ".join(f"{r['phases_median'][p] * 1e3:4.1f}/{r['phases_mean'][p] * 1e3:5.1f}"
                         for p in FAST_PHASES)
              + f"  {r['searches']:>3d}/{r['steps']}  {r['iterations']:.1f}")
    print("(phases: median/mean wall ms; rest = the step less neighbours, operators, setup "
          "and solve (shifting, predictor, corrector); loop = the run loop between steps)")
    print("PySPH, the same Taylor-Green (published anchor, ms/step): ISPH 144 serial / "
          "120-131 OpenMP; SISPH 107 serial / 60-62 OpenMP")
    ds = xr.Dataset(attrs={
        "title": "sphlab step cost of issue 15's fast flows (benchmarks/step_cost.py "
                 "--part fast_flows)",
        "machine": f"{os.cpu_count()} CPUs", "load_average_before": ff["load_before"][0],
        "spatial_order": ff.get("spatial_order", 1),
        "load_average_after": ff["load_after"][0],
        "note": "wall times on a shared machine: medians, and CPU time",
        "pysph_isph_serial_ms": PYSPH_MS["ISPH serial"],
        "pysph_isph_openmp_ms": list(PYSPH_MS["ISPH OpenMP"]),
        "pysph_sisph_serial_ms": PYSPH_MS["SISPH serial"],
        "pysph_sisph_openmp_ms": list(PYSPH_MS["SISPH OpenMP"]),
        "runs": json.dumps({k: " ".join([p, *("--set " + x for x in s)])
                            for k, (p, s) in (FAST_FLOWS | EXTRA_RUNS).items()})})
    ds = ds.assign_coords(variant=names, phase=list(FAST_PHASES))
    V = ff["variants"]
    for key in ("median_wall", "mean_wall", "median_cpu", "mean_cpu", "loop_cpu_median"):
        ds[key] = ("variant", [V[k][key] for k in names], {"units": "s"})
    ds["phase_median"] = (("variant", "phase"), [[V[k]["phases_median"][p]
                                                   for p in FAST_PHASES] for k in names],
                          {"units": "s", "long_name": "median wall time per phase"})
    ds["phase_mean"] = (("variant", "phase"), [[V[k]["phases_mean"][p]
                                                 for p in FAST_PHASES] for k in names],
                        {"units": "s", "long_name": "mean wall time per phase"})
    for key in ("threads", "searches", "steps", "n"):
        ds[key] = ("variant", [V[k][key] for k in names], {"units": "1"})
    ds["iterations"] = ("variant", [V[k]["iterations"] for k in names], {"units": "1"})
    ds["search"] = ("variant", [V[k]["search"] for k in names])
    ds["pair_backend"] = ("variant", [V[k]["backend"] for k in names])
    ds["solver_engine"] = ("variant", [V[k].get("engine", "pyamg") for k in names])
    ds.attrs["numba_threads_available"] = _numba_threads()
    print(f"wrote {write_atomic(ds, RESULTS / f'{stem}.nc')}")


def _numba_threads() -> int:
    try:
        import numba
    except ImportError:
        return 1
    return int(numba.config.NUMBA_NUM_THREADS)


# --------------------------------------------------------------------------- scaling
def child(n: int, steps: int, warmup: int, solver: str, jacobi: bool,
          placement: str = "lattice", unordered: bool = False) -> dict:
    """One particle count in this (fresh) process; returns a JSON-able dict.
    ``unordered``: a Poisson-disk start in the sampler's order, not the spatial one
    (``sphlab.placement.SPATIAL_ORDER`` off), to measure what the order is worth."""
    from sphlab_plugins import solvers as S

    from sphlab import placement as P
    from sphlab.stepper import blas_threads

    P.SPATIAL_ORDER = not unordered

    t0 = time.perf_counter()
    sim = _simulation(n, VARIANTS[solver], dt=cfl_dt(n), numerics=NUMERICS.get(solver),
                      placement=placement)
    st = sim.stepper
    build = time.perf_counter() - t0
    systems = []
    orig = st.solver.solve

    def spy(K, f, x0=None, nullspace=None):
        systems[:] = [(K, f, nullspace)]
        return orig(K, f, x0=x0, nullspace=nullspace)

    st.solver.solve = spy
    wall, cpu, its, ph = [], [], [], []
    for k in range(warmup + steps):
        c0 = time.process_time()
        rep = st.step(sim.state)
        if k >= warmup:
            cpu.append(time.process_time() - c0)
            wall.append(rep.step_seconds)
            its.append(rep.solver_iterations)
            ph.append(_phases(rep))
    # the peak of the run itself (searches, steps), before the cold solves below build
    # hierarchies of their own
    rss_steps = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    K, f, null = systems[0]
    cold = {}
    with blas_threads(1):
        params = {k: v for k, v in VARIANTS[solver].items() if k != "name"}
        s = S.PyAMGCG(**params) if VARIANTS[solver]["name"] == "pyamg_cg" \
            else S.PyAMGRugeStuben(**params)
        _, info = s.solve(K, f, nullspace=null)
        cold["amg"] = info.iterations
        cold["amg_seconds"] = info.setup_seconds + info.solve_seconds
        if jacobi:
            _, info = S.CGJacobi(maxiter=20000).solve(K, f, nullspace=null)
            cold["jacobi"] = info.iterations if info.converged else -info.iterations
            cold["jacobi_seconds"] = info.solve_seconds
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return {"n": int(sim.setup.n), "build_seconds": build, "wall": wall, "cpu": cpu,
            "iterations": its, "phases": ph, "cold": cold,
            "searches": int(st.plist.n_builds), "steps": warmup + steps,
            "pairs": int(st.plist.n_pairs), "nnz": int(st.plist.n_nz),
            "backend": st.plist.backend,
            "peak_rss_bytes": int(ru.ru_maxrss) * 1024, "peak_rss_steps_bytes": int(rss_steps)}


def scaling(sizes: list[int], steps: int, warmup: int, solver: str,
            placement: str = "lattice", unordered: bool = False) -> list[dict]:
    out = []
    for n in sizes:
        cmd = [sys.executable, str(Path(__file__).resolve()), "--child", str(n),
               "--steps", str(steps), "--warmup", str(warmup), "--solver", solver,
               "--placement", placement, *(["--unordered"] if unordered else [])]
        if n <= 300_000:
            cmd.append("--jacobi")
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, cwd=HERE.parent)
        if r.returncode != 0:
            print(r.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"child N={n} failed")
        d = json.loads(r.stdout.strip().splitlines()[-1])
        d["process_seconds"] = time.perf_counter() - t0
        out.append(d)
        print(f"  N={d['n']:>9,d}: {np.mean(d['wall']) * 1e3:8.1f} ms/step (mean wall), "
              f"{np.median(d['cpu']) * 1e3:8.1f} ms (median cpu), "
              f"peak RSS {d['peak_rss_bytes'] / 2**30:5.2f} GiB", flush=True)
    return out


# --------------------------------------------------------------------------- report
def fit_exponent(n: np.ndarray, t: np.ndarray) -> float:
    """Slope of log t against log N (least squares)."""
    return float(np.polyfit(np.log(n), np.log(t), 1)[0])


def report(cmp: dict | None, scal: list[dict] | None, solver: str,
           placement: str = "lattice", unordered: bool = False,
           stem: str | None = None) -> None:
    import xarray as xr

    ds = xr.Dataset(attrs={"title": "sphlab step cost (benchmarks/step_cost.py)",
                           "machine": f"{os.cpu_count()} CPUs",
                           "note": "wall times on a shared machine: medians, and CPU time"})
    if cmp is not None:
        names = [*VARIANTS, "baseline"]
        print(f"\nOne step at N = {N_CHAPTER:,} (lattice spin-down, walls, rtol 1e-8), "
              f"{cmp['steps']} steps each, interleaved; ms")
        print(f"{'step':18s} {'median':>8s} {'mean':>8s} {'cpu':>8s} {'x base':>7s} "
              + " ".join(f"{p:>10s}" for p in PHASES) + "  its")
        b = cmp["baseline"]["median_wall"]
        for k in names:
            r = cmp[k]
            print(f"{k:18s} {r['median_wall'] * 1e3:8.1f} {r['mean_wall'] * 1e3:8.1f} "
                  f"{r['median_cpu'] * 1e3:8.1f} {b / r['median_wall']:7.2f} "
                  + " ".join(f"{r['phases_median'][p] * 1e3:10.1f}" for p in PHASES)
                  + f"  {r['iterations']:.1f}")
        print(f"baseline with default BLAS threads, one step: "
              f"{cmp['baseline_default_threads_one_step'] * 1e3:.0f} ms; neighbour "
              f"searches {cmp['searches']}, AMG hierarchies {cmp['hierarchies']}; pair "
              f"loops {cmp['backends']}")
        ds = ds.assign_coords(variant=names, phase=list(PHASES))
        for key in ("median_wall", "mean_wall", "median_cpu", "mean_cpu", "iterations"):
            ds[f"compare_{key}"] = ("variant", [cmp[k][key] for k in names])
        ds["compare_phase_median"] = (("variant", "phase"),
                                      [[cmp[k]["phases_median"][p] for p in PHASES]
                                       for k in names])
        ds["compare_phase_mean"] = (("variant", "phase"),
                                    [[cmp[k]["phases_mean"][p] for p in PHASES]
                                     for k in names])
        for v in ds.data_vars:
            if v.startswith("compare_") and v != "compare_iterations":
                ds[v].attrs["units"] = "s"
        ds["compare_iterations"].attrs["units"] = "1"
        ds["compare_pair_backend"] = ("variant", [cmp["backends"].get(k, "numpy (baseline)")
                                                  for k in names])
        ds.attrs["compare_speedup_median_wall"] = b / cmp["pyamg_rs_fb"]["median_wall"]
        ds.attrs["baseline_default_threads_one_step_s"] = \
            cmp["baseline_default_threads_one_step"]
    if scal:
        n = np.array([d["n"] for d in scal], float)
        mean_wall = np.array([np.mean(d["wall"]) for d in scal])
        med_cpu = np.array([np.median(d["cpu"]) for d in scal])
        mean_cpu = np.array([np.mean(d["cpu"]) for d in scal])
        k_wall = fit_exponent(n, mean_wall)
        k_cpu = fit_exponent(n, mean_cpu)
        amg_w = np.array([np.mean(d["iterations"]) for d in scal])
        amg_c = np.array([d["cold"]["amg"] for d in scal], float)
        jac = np.array([d["cold"].get("jacobi", np.nan) for d in scal], float)
        rss = np.array([d["peak_rss_bytes"] for d in scal], float)
        rss_steps = np.array([d.get("peak_rss_steps_bytes", np.nan) for d in scal], float)
        print(f"\nScaling ({solver}, {placement} start"
              + (" in the sampler's order" if unordered else "")
              + f", {scal[0].get('backend')} pair "
              "loops); time per step includes amortised neighbour searches")
        phase = np.array([[np.mean([p[q] for p in d["phases"]]) for q in PHASES]
                          for d in scal])
        print(f"{'N':>10s} {'mean ms':>9s} {'cpu ms':>9s} {'us/part':>8s} {'AMG warm':>9s} "
              f"{'AMG cold':>9s} {'Jacobi':>8s} {'RSS GiB':>8s} {'run GiB':>8s} {'searches':>8s}  "
              + " ".join(f"{q:>10s}" for q in PHASES))
        for i, d in enumerate(scal):
            print(f"{int(n[i]):>10,d} {mean_wall[i] * 1e3:9.1f} {mean_cpu[i] * 1e3:9.1f} "
                  f"{mean_cpu[i] / n[i] * 1e6:8.2f} {amg_w[i]:9.1f} {amg_c[i]:9.0f} "
                  f"{jac[i]:8.0f} {rss[i] / 2**30:8.2f} {rss_steps[i] / 2**30:8.2f} "
                  f"{d['searches']:>4d}/{d['steps']}    "
                  + " ".join(f"{t * 1e3:10.1f}" for t in phase[i]))
        print("(phases: mean wall ms per step; RSS: peak of the process, the cold solves "
              "included; run: peak before them, searches and steps only)")
        spread = (amg_c.max() - amg_c.min()) / amg_c.min()
        print(f"fitted exponent: time ~ N^{k_cpu:.3f} (CPU), N^{k_wall:.3f} (wall); "
              f"AMG-CG cold iterations spread {100 * spread:.0f}% over the range")
        ds = ds.assign_coords(n=n.astype(int), phase=list(PHASES))
        ds["mean_step_seconds"] = ("n", mean_wall, {"units": "s"})
        ds["mean_step_cpu_seconds"] = ("n", mean_cpu, {"units": "s"})
        ds["median_step_cpu_seconds"] = ("n", med_cpu, {"units": "s"})
        ds["phase_seconds"] = (("n", "phase"), phase,
                               {"units": "s", "long_name": "mean wall time per phase"})
        ds["amg_iterations_warm"] = ("n", amg_w, {"units": "1"})
        ds["amg_iterations_cold"] = ("n", amg_c, {"units": "1"})
        ds["jacobi_iterations_cold"] = ("n", jac, {"units": "1",
                                                   "long_name": "CG-Jacobi from zero"})
        ds["peak_rss_bytes"] = ("n", rss, {"units": "bytes"})
        ds["peak_rss_steps_bytes"] = ("n", rss_steps, {
            "units": "bytes", "long_name": "peak RSS before the cold solves (the run)"})
        ds.attrs["scaling_solver"] = solver
        ds.attrs["scaling_placement"] = placement
        ds["build_seconds"] = ("n", np.array([d["build_seconds"] for d in scal]),
                               {"units": "s", "long_name": "scene build (placement cached)"})
        ds.attrs["scaling_pair_backend"] = str(scal[0].get("backend"))
        ds.attrs["scaling_exponent_cpu"] = k_cpu
        ds.attrs["scaling_exponent_wall"] = k_wall
        ds.attrs["amg_cold_iteration_spread"] = spread
    from sphlab.output import write_atomic

    # one file per part (and per solver for the scaling), so parts can be rerun alone
    stem = stem or "step_cost_" + "_".join((["compare"] if cmp is not None else [])
                                   + ([f"scaling_{solver}"] if scal else [])
                                   + (["poisson_disk"] if scal and placement != "lattice"
                                      else [])
                                   + (["unordered"] if scal and unordered
                                      and placement != "lattice" else []))
    ds.attrs["spatial_order"] = int(not unordered)
    print(f"wrote {write_atomic(ds, RESULTS / f'{stem}.nc')}")


def main() -> None:
    warnings.filterwarnings("ignore")
    sys.path.insert(0, str(HERE))
    ap = argparse.ArgumentParser()
    ap.add_argument("--part", choices=("all", "compare", "scaling", "fast_flows"),
                    default="all")
    ap.add_argument("--threads", default="1,2",
                    help="fast_flows: thread counts (numerics.threads), comma-separated")
    ap.add_argument("--skins", default="0.3",
                    help="fast_flows: Verlet skins in units of h, comma-separated")
    ap.add_argument("--engines", default=None,
                    help="fast_flows: the solver's engine values side by side, e.g. "
                         "pyamg,numba (default: the configs' own, auto)")
    ap.add_argument("--builds", default=None,
                    help="fast_flows: the solver's build values side by side, e.g. "
                         "lean,pyamg (default: the configs' own, lean)")
    ap.add_argument("--smoothers", default=None,
                    help="fast_flows: the solver's smoother values side by side, e.g. "
                         "gauss_seidel,jacobi (default: the configs' own)")
    ap.add_argument("--solvers", default=None,
                    help="fast_flows: VARIANTS of pyamg_rs side by side, e.g. "
                         "pyamg_rs_fb,pyamg_rs_fb_theta0.05_mc300 (their keywords set on "
                         "the configs' solver)")
    ap.add_argument("--runs", default=None,
                    help="fast_flows: the runs, comma-separated, of "
                         + ", ".join([*FAST_FLOWS, *EXTRA_RUNS])
                         + " (default: spin_down,taylor_green)")
    ap.add_argument("--stem", default=None,
                    help="the results file's name (fast_flows: default "
                         "step_cost_fast_flows[_skins][_engines]; scaling: default "
                         "step_cost_scaling_<solver>[_poisson_disk])")
    ap.add_argument("--block", type=int, default=5,
                    help="fast_flows: steps of one variant before the next one's")
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--sizes", default="4000,16000,64000,256000,1000000")
    ap.add_argument("--solver", default="pyamg_rs_fb", choices=list(VARIANTS),
                    help="the scaling part's solver (default pyamg_rs_fb: the chapter "
                         "configs' solver before session 11; theirs now: "
                         "pyamg_rs_fb_theta0.05_mc300)")
    ap.add_argument("--child", type=int)
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--jacobi", action="store_true")
    ap.add_argument("--placement", choices=("lattice", "poisson_disk"), default="lattice",
                    help="the scaling part's start: the lattice (as before session 8) or "
                         "the configs' relaxed Poisson-disk sample (issue 15; the first "
                         "build at 10^6 takes ~40 min, then it is cached)")
    ap.add_argument("--unordered", action="store_true",
                    help="Poisson-disk starts in the sampler's order (before session 10), "
                         "not in the spatial order (scaling and fast_flows)")
    a = ap.parse_args()
    if a.child:
        print(json.dumps(child(a.child, a.steps, a.warmup, a.solver, a.jacobi,
                               a.placement, a.unordered)))
        return
    if a.part == "fast_flows":
        skins = [float(k) for k in a.skins.split(",")]
        report_fast_flows(fast_flows([int(t) for t in a.threads.split(",")], skins,
                                     a.repeats if a.repeats != 30 else 40, a.block,
                                     a.warmup if a.warmup != 3 else 5,
                                     a.engines.split(",") if a.engines else None,
                                     a.smoothers.split(",") if a.smoothers else None,
                                     a.unordered,
                                     a.solvers.split(",") if a.solvers else None,
                                     a.runs.split(",") if a.runs else None,
                                     a.builds.split(",") if a.builds else None),
                          a.stem or ("step_cost_fast_flows"
                                     + ("_skins" if len(skins) > 1 else "")
                                     + ("_engines" if a.engines else "")
                                     + ("_smoothers" if a.smoothers else "")
                                     + ("_solvers" if a.solvers else "")
                                     + ("_builds" if a.builds else "")
                                     + ("_unordered" if a.unordered else "")))
        return
    sizes = [int(s) for s in a.sizes.split(",")]
    repeats = a.repeats
    if a.quick:
        sizes, repeats, a.steps = [s for s in sizes if s <= 64000], 8, 4
    cmp = compare(repeats) if a.part in ("all", "compare") else None
    scal = scaling(sizes, a.steps, a.warmup, a.solver, a.placement, a.unordered) \
        if a.part in ("all", "scaling") else None
    report(cmp, scal, a.solver, a.placement, a.unordered, a.stem)


if __name__ == "__main__":
    main()
