"""What the single-phase fast path saves: the spin-down stepped with the uniform-property
path (``numerics.two_phase: auto``) and with the general two-phase path forced
(``numerics.two_phase: always``), from the same initial state, plus a two-phase scene
(Rayleigh-Taylor, always general) at a similar particle count for reference.

    python benchmarks/two_phase_cost.py            # 1,600 and 14,273 particles
    python benchmarks/two_phase_cost.py --quick    # 1,600 only

Prints a table and writes benchmarks/results/two_phase_cost.nc (one row per case).
Timings are medians over the measured steps (after warm-up steps); the viscous-term time is
the reference-path ``ISPHStepper.viscous_acceleration`` on one set of pairs, timed alone
(the fastest of 10 calls, the least disturbed by other processes).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import xarray as xr

from sphlab import config as C
from sphlab.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "two_phase_cost.nc"


def measure(config: str, overrides: dict, steps: int, warmup: int) -> dict[str, float]:
    """Median timings of ``steps`` steps after ``warmup`` steps (seconds)."""
    cfg = C.load(ROOT / "configs" / config, {"time.t_end": 1000.0, **overrides})
    sim = Simulation(cfg)
    st = sim.stepper
    reps = []
    for k in range(warmup + steps):
        rep = st.step(sim.state)
        if k >= warmup:
            reps.append(rep)
    pairs = st.pairs(sim.state.x)
    t_visc = []
    for _ in range(10):
        t0 = time.perf_counter()
        st.viscous_acceleration(pairs, sim.state.v)
        t_visc.append(time.perf_counter() - t0)

    def med(name: str) -> float:
        return float(np.median([getattr(r, name) for r in reps]))

    return {"n_particles": sim.setup.n, "uniform_path": int(st.uniform),
            "gravity_assembled": int(st.gravity is not None),
            "step_seconds": med("step_seconds"), "operator_seconds": med("operator_seconds"),
            "solver_seconds": med("solver_seconds") + med("setup_seconds"),
            "neighbour_seconds": med("neighbour_seconds"),
            "viscous_seconds": float(np.min(t_visc)),
            "solver_iterations": med("solver_iterations")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,600 particles only")
    ap.add_argument("--steps", type=int, default=10, help="measured steps per case")
    ap.add_argument("--warmup", type=int, default=3, help="unmeasured steps first")
    ap.add_argument("-o", "--output", default=str(OUT))
    args = ap.parse_args(argv)
    sizes = [1600] if args.quick else [1600, 14273]
    cases = []
    for n in sizes:
        for mode in ("auto", "always"):
            cases.append((f"spindown N={n} two_phase={mode}", "vortex_spindown.yaml",
                          {"particles.n": n, "scene.placement": "lattice",
                           "numerics.two_phase": mode}))
        n_rt = 1200 if n == 1600 else 12400
        cases.append((f"rayleigh_taylor N={n_rt} (two phases)", "rayleigh_taylor.yaml",
                      {"particles.n": n_rt, "scene.placement": "lattice"}))
    rows = []
    for name, config, over in cases:
        r = measure(config, over, args.steps, args.warmup)
        r["case"] = name
        rows.append(r)
    head = (f"{'case':42s} {'N':>6s} {'path':>8s} {'step ms':>8s} {'ops ms':>8s} "
            f"{'solve ms':>8s} {'visc ms':>8s} {'iters':>6s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:42s} {r['n_particles']:6d} "
              f"{'uniform' if r['uniform_path'] else 'general':>8s} "
              f"{1e3 * r['step_seconds']:8.1f} {1e3 * r['operator_seconds']:8.1f} "
              f"{1e3 * r['solver_seconds']:8.1f} {1e3 * r['viscous_seconds']:8.2f} "
              f"{r['solver_iterations']:6.0f}")
    for n in sizes:
        a = next(r for r in rows if r["case"] == f"spindown N={n} two_phase=auto")
        b = next(r for r in rows if r["case"] == f"spindown N={n} two_phase=always")
        def saved(key: str, a=a, b=b) -> float:
            return 100.0 * (1.0 - a[key] / b[key])

        print(f"N={n}: the uniform path saves {saved('step_seconds'):.1f}% of the step, "
              f"{saved('operator_seconds'):.1f}% of the operators, "
              f"{saved('viscous_seconds'):.1f}% of the viscous term")
    units = {"n_particles": "1", "uniform_path": "1", "gravity_assembled": "1",
             "step_seconds": "s", "operator_seconds": "s", "solver_seconds": "s",
             "neighbour_seconds": "s", "viscous_seconds": "s", "solver_iterations": "1"}
    long = {"n_particles": "particles", "uniform_path": "1: uniform-property fast path",
            "gravity_assembled": "1: the step adds a body force",
            "step_seconds": "median wall time of a step",
            "operator_seconds": "median wall time of the SPH operators and PPE assembly",
            "solver_seconds": "median wall time of the pressure solve (set-up included)",
            "neighbour_seconds": "median wall time of the neighbour search",
            "viscous_seconds": "wall time of the Morris viscous term alone (reference path, "
                               "fastest of 10 calls)",
            "solver_iterations": "median solver iterations"}
    ds = xr.Dataset({k: xr.Variable("case", np.array([r[k] for r in rows]),
                                    {"units": units[k], "long_name": long[k]})
                     for k in units},
                    coords={"case": [r["case"] for r in rows]},
                    attrs={"title": "sphlab: cost of the general two-phase path",
                           "steps": args.steps, "warmup": args.warmup})
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    from sphlab.output import write_atomic

    write_atomic(ds, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
