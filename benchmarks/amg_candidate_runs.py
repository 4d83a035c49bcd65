"""The configs' AMG solver against the session-11 candidate on the chapter's other runs.

    python benchmarks/amg_candidate_runs.py                   # 8 runs, ~3 min at load 4
    python benchmarks/amg_candidate_runs.py --quick           # 6 steps after 2, smoke test
    python benchmarks/amg_candidate_runs.py --runs rayleigh_taylor,dam_break --steps 60
    python benchmarks/amg_candidate_runs.py --runs rayleigh_taylor --t-start 3   # developed

The candidate is ``solver: {name: pyamg_rs, sweep: forward_backward, theta: 0.05,
max_coarse: 300}`` (docs/performance.md, "Issue 15, session 11"). Each run is its config
at its own particle count, as ``sphlab run CONFIG`` runs it (``numerics.threads=1`` so that
the two-core machine's other jobs do not share a step's threads), once with the config's
own solver and once with its keywords set to the candidate's (``rtol`` stays the
config's). Both simulations live in one process and step through ``Simulation.run`` (its
checks: a solve that does not converge, a blow-up, stop the run and are reported) in
blocks of ``--block`` steps taken in turn, the order reversed every block, so that the
machine's load hits both alike. After ``--warmup`` steps, per step: CPU time, wall time,
the solve's and set-up's wall time and the AMG-CG iterations (summed over a step's
solves). Then every solver, fresh, solves the configs' run's last PPE system from zero
(warm starts hide what a hierarchy does with the coefficient jumps). After the last step
the states are compared with the configs' solver's: max |v_a - v_b| (absolute, and over
max |v_a|), max |x_a - x_b| / dx and the pressure difference (means removed) / max |p_a|,
which at the solver's rtol should be far below the flow's own changes.

The runs (``RUNS``): the chapter study's (configs/studies/thesis.yaml) not measured in
session 11, i.e. Rayleigh-Taylor with both perturbations, the rising drop and the
viscous spin-down; the free-surface dam break (configs/reference/dam_break.yaml, a
Dirichlet PPE; its config solves with smoothed aggregation, ``pyamg_cg``, so the V-cycle
of the other configs, ``rs_v``, runs beside it); the stratified tank at density ratio 2
(its config) and 1000, and Rayleigh-Taylor at density ratio 1000 (strong coefficient
jumps; ``checks.density_error_max`` raised to 2 x ratio as docs/two_phase.md does); the
spin-down and the tank (configs/kelvin_helmholtz.yaml) as the controls of session 11.

Results: a table on stdout and ``benchmarks/results/amg_candidate_runs.nc`` (``--stem``).
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

CANDIDATE = {"name": "pyamg_rs", "sweep": "forward_backward", "theta": 0.05,
             "max_coarse": 300}
#: the V-cycle of the configs (for a config whose own solver is another)
RS_V = {"name": "pyamg_rs", "sweep": "forward_backward"}

#: name: (config, --set items, extra solvers beside the config's and the candidate)
RUNS = {
    "rayleigh_taylor": ("configs/rayleigh_taylor.yaml", [], []),
    "rayleigh_taylor_long_wave": ("configs/rayleigh_taylor_long_wave.yaml", [], []),
    "rising_drop": ("configs/rising_drop.yaml", [], []),
    "spindown_viscous": ("configs/vortex_spindown_viscous.yaml", [], []),
    "dam_break": ("configs/reference/dam_break.yaml", [], ["rs_v"]),
    "stratified_tank": ("configs/stratified_tank.yaml", [], []),
    "stratified_tank_r1000": ("configs/stratified_tank.yaml",
                              ["scene.density_ratio=1000", "checks.density_error_max=2000"],
                              []),
    "rayleigh_taylor_r1000": ("configs/rayleigh_taylor.yaml",
                              ["scene.density_ratio=1000", "checks.density_error_max=2000"],
                              []),
    "spindown": ("configs/vortex_spindown.yaml", [], []),
    "kelvin_helmholtz": ("configs/kelvin_helmholtz.yaml", [], []),
}
DEFAULT_RUNS = [k for k in RUNS if k not in ("spindown", "kelvin_helmholtz")]


def _solver_sets(label: str, own: dict) -> list[str]:
    """--set items that turn the config's solver ``own`` into ``label``'s."""
    if label == "configs":
        return []
    target = CANDIDATE if label == "candidate" else RS_V
    sets = [f"solver.{k}={v}" for k, v in target.items()]
    if own.get("name") != target["name"]:  # keep only the keys both solvers take
        sets = [f"solver.name={target['name']}", f"solver.rtol={own.get('rtol', 1e-8)}",
                *sets[1:]]
    return sets


def build(run: str, label: str, threads: int):
    from sphlab.config import load, load_yaml, parse_set
    from sphlab.simulation import Simulation

    path, sets, _ = RUNS[run]
    own = load_yaml(HERE.parent / path).get("solver", {})
    items = [*sets, f"numerics.threads={threads}", "checkpoint.every_steps=0",
             "checkpoint.every_minutes=0", *_solver_sets(label, own)]
    if label != "configs" and own.get("name") != "pyamg_rs":
        # a solver of another family: the config's solver block replaced, not merged
        over = parse_set([x for x in items if not x.startswith("solver.")])
        over["solver"] = {k.split(".", 1)[1]: v for k, v in
                          parse_set([x for x in items if x.startswith("solver.")]).items()}
    else:
        over = parse_set(items)
    cfg = load(HERE.parent / path, over)
    sim = Simulation(cfg)
    rows: list[dict] = []
    st = sim.stepper
    orig = st.step

    def step(state, orig=orig, rows=rows):
        w0, c0 = time.perf_counter(), time.process_time()
        rep = orig(state)
        rows.append({"cpu": time.process_time() - c0, "wall": time.perf_counter() - w0,
                     "solve": rep.solver_seconds, "setup": rep.setup_seconds,
                     "its": rep.solver_iterations, "converged": bool(rep.solver_converged),
                     "residual": rep.solver_residual, "dt": float(st.dt)})
        return rep

    st.step = step
    solve = st.solver.solve

    def spy(K, f, *args, **kw):  # the last PPE system, for the solves from zero
        sim.last_system = (K, f, kw.get("nullspace"))
        return solve(K, f, *args, **kw)

    st.solver.solve = spy
    return sim, rows, dict(cfg.solver.model_dump() if hasattr(cfg.solver, "model_dump")
                           else vars(cfg.solver))


def measure(run: str, steps: int, warmup: int, block: int, threads: int,
            t_start: float = 0.0) -> dict:
    labels = ["configs", "candidate", *RUNS[run][2]]
    sims = {lab: build(run, lab, threads) for lab in labels}
    status, pre = {}, {}
    if t_start > 0:  # both runs to t_start unmeasured, in half seconds of flow in turn
        t = 0.0
        while t < t_start and len(status) < len(labels):
            t = min(t + 0.5, t_start)
            for lab in labels:
                sim = sims[lab][0]
                if lab not in status:
                    sim.cfg.time.t_end = t
                    sim.run(progress=False)
                    if sim.status.status != "ok":
                        status[lab] = f"{sim.status.status}: {sim.status.reason}"
        for lab in labels:
            rows = sims[lab][1]
            pre[lab] = (len(rows), float(np.mean([x["its"] for x in rows])),
                        int(sum(not x["converged"] for x in rows)))
            rows.clear()  # the same list the step wrapper appends to
    load0 = os.getloadavg()[0]
    done, k_block = 0, 0
    while done < warmup + steps:
        k = warmup if done < warmup else min(block, warmup + steps - done)
        order = labels if k_block % 2 == 0 else labels[::-1]
        for lab in order:
            if lab in status:
                continue
            sim = sims[lab][0]
            sim.cfg.time.t_end = float(sim.state.t) + k * float(sim.stepper.dt)
            # (an adaptive run, the dam break, takes about k steps of its own size: both
            # solvers' runs end the block at the same time, their last step clipped alike)
            sim.run(progress=False)
            if sim.status.status != "ok":
                status[lab] = f"{sim.status.status}: {sim.status.reason}"
        done += k
        k_block += 1
    out = {"n": None, "load": (load0, os.getloadavg()[0]), "solvers": {}}
    ref = sims["configs"][0]
    cold = _from_zero(ref.last_system, {lab: sims[lab][0].cfg for lab in labels})
    dx = float(getattr(ref.setup, "dx", 0.0)) or 1.0
    for lab in labels:
        sim, rows, solver = sims[lab]
        r = rows[warmup:]
        st = sim.state
        same = st.x.shape == ref.state.x.shape
        vmax = float(np.abs(ref.state.v).max()) or 1.0
        pa, pb = ref.state.p - ref.state.p.mean(), st.p - st.p.mean()
        out["n"] = int(sim.setup.n)
        out["solvers"][lab] = {
            "solver": {k: v for k, v in solver.items() if v is not None},
            "status": status.get(lab, "ok"), "steps": len(r), "step": int(st.step),
            "t": float(st.t),
            "cpu_median": float(np.median([x["cpu"] for x in r])) if r else np.nan,
            "cpu_mean": float(np.mean([x["cpu"] for x in r])) if r else np.nan,
            "wall_median": float(np.median([x["wall"] for x in r])) if r else np.nan,
            "solve_mean": float(np.mean([x["solve"] for x in r])) if r else np.nan,
            "setup_mean": float(np.mean([x["setup"] for x in r])) if r else np.nan,
            "its_mean": float(np.mean([x["its"] for x in r])) if r else np.nan,
            "its_max": int(max(x["its"] for x in r)) if r else -1,
            "its_zero": cold[lab][0], "zero_converged": cold[lab][1],
            "unconverged": int(sum(not x["converged"] for x in rows))
            + pre.get(lab, (0, 0.0, 0))[2],
            "pre_steps": pre.get(lab, (0, 0.0, 0))[0],
            "pre_its_mean": pre.get(lab, (0, np.nan, 0))[1],
            "residual_max": float(max(x["residual"] for x in rows)) if rows else np.nan,
            "v_max": float(np.abs(st.v).max()),
            "dv_abs": float(np.abs(st.v - ref.state.v).max()) if same else np.nan,
            "dv_rel": float(np.abs(st.v - ref.state.v).max() / vmax) if same else np.nan,
            "dx_rel": float(np.abs(st.x - ref.state.x).max() / dx) if same else np.nan,
            "dp_rel": float(np.abs(pb - pa).max() / (np.abs(pa).max() or 1.0))
            if same else np.nan,
        }
    return out


def _from_zero(system, cfgs: dict) -> dict:
    """Each solver, fresh (its own hierarchy), on the configs' run's last PPE system from
    x = 0: (iterations, converged); one BLAS thread."""
    from sphlab.simulation import make_solver
    from sphlab.stepper import blas_threads

    K, f, null = system
    out = {}
    with blas_threads(1):
        for lab, cfg in cfgs.items():
            _, info = make_solver(cfg).solve(K, f, nullspace=null)
            out[lab] = (int(info.iterations), bool(info.converged))
    return out


def main() -> None:
    warnings.filterwarnings("ignore")
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default=",".join(DEFAULT_RUNS),
                    help=f"of {', '.join(RUNS)}")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--block", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--t-start", type=float, default=0.0,
                    help="run both to this time (s) unmeasured first: a developed flow")
    ap.add_argument("--quick", action="store_true", help="6 steps after 2, blocks of 2")
    ap.add_argument("--stem", default="amg_candidate_runs")
    a = ap.parse_args()
    if a.quick:
        a.steps, a.warmup, a.block = 6, 2, 2
        if a.stem == "amg_candidate_runs":
            a.stem = "amg_candidate_runs_quick"
    runs = a.runs.split(",")
    res = {}
    for run in runs:
        t0 = time.perf_counter()
        res[run] = d = measure(run, a.steps, a.warmup, a.block, a.threads, a.t_start)
        c, s = d["solvers"]["configs"], d["solvers"]["candidate"]
        print(f"{run:28s} N={d['n']:>6,d} load {d['load'][0]:.1f}-{d['load'][1]:.1f} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        for lab, r in d["solvers"].items():
            print(f"    {lab:10s} cpu {r['cpu_median'] * 1e3:7.1f} ms (mean "
                  f"{r['cpu_mean'] * 1e3:7.1f}; solve {r['solve_mean'] * 1e3:6.1f}, setup "
                  f"{r['setup_mean'] * 1e3:5.1f}) its {r['its_mean']:5.2f} (max "
                  f"{r['its_max']}; from zero {r['its_zero']}), unconverged {r['unconverged']}, "
                  f"{r['status']}; "
                  f"max|v| {r['v_max']:.2e}, |dv| {r['dv_abs']:.1e}, /|v| {r['dv_rel']:.1e}, "
                  f"|dx|/dx {r['dx_rel']:.1e}, "
                  f"|dp|/|p| {r['dp_rel']:.1e}", flush=True)
        if a.t_start > 0:
            print("    before t_start: " + ", ".join(
                f"{lab} {r['pre_steps']} steps, {r['pre_its_mean']:.2f} its"
                for lab, r in d["solvers"].items()), flush=True)
        print(f"    candidate / configs, CPU median: {s['cpu_median'] / c['cpu_median']:.3f}",
              flush=True)
    import xarray as xr

    from sphlab.output import write_atomic

    labels = sorted({lab for d in res.values() for lab in d["solvers"]},
                    key=["configs", "candidate", "rs_v"].index)
    keys = ("cpu_median", "cpu_mean", "wall_median", "solve_mean", "setup_mean", "its_mean",
            "its_max", "its_zero", "zero_converged", "unconverged", "residual_max", "v_max",
            "dv_abs", "dv_rel", "dx_rel", "dp_rel", "steps", "t",
            "pre_steps", "pre_its_mean")
    data = {k: np.full((len(runs), len(labels)), np.nan) for k in keys}
    stat = np.full((len(runs), len(labels)), "", dtype=object)
    for i, run in enumerate(runs):
        for j, lab in enumerate(labels):
            r = res[run]["solvers"].get(lab)
            if r is None:
                stat[i, j] = "not run"
                continue
            for k in keys:
                data[k][i, j] = r[k]
            stat[i, j] = r["status"]
    ds = xr.Dataset({k: (("run", "solver"), v) for k, v in data.items()},
                    coords={"run": runs, "solver": labels})
    ds["status"] = (("run", "solver"), stat.astype(str))
    ds["n"] = ("run", [res[r]["n"] for r in runs])
    ds["load"] = ("run", [float(np.mean(res[r]["load"])) for r in runs])
    for k in ("cpu_median", "cpu_mean", "wall_median", "solve_mean", "setup_mean"):
        ds[k].attrs["units"] = "s"
    ds.attrs.update({
        "title": "configs' solver vs the session-11 AMG candidate on the chapter's runs "
                 "(benchmarks/amg_candidate_runs.py)",
        "candidate": json.dumps(CANDIDATE), "rs_v": json.dumps(RS_V),
        "runs": json.dumps({k: " ".join([RUNS[k][0], *("--set " + x for x in RUNS[k][1])])
                            for k in runs}),
        "solvers_used": json.dumps({r: {lab: d["solver"] for lab, d in
                                        res[r]["solvers"].items()} for r in runs},
                                   default=str),
        "steps": a.steps, "warmup": a.warmup, "t_start": a.t_start, "block": a.block,
        "threads": a.threads,
        "machine": f"{os.cpu_count()} CPUs, shared",
        "note": "both solvers in one process, blocks in turn (order reversed every block); "
                "dv_rel etc.: the solver's state against the configs' after the last step"})
    print(f"wrote {write_atomic(ds, RESULTS / f'{a.stem}.nc')}")


if __name__ == "__main__":
    main()
