"""What the single-phase fast path saves: the spin-down stepped with the uniform-property
path (``numerics.two_phase: auto``) and with the general two-phase path forced
(``numerics.two_phase: always``), from the same initial state, plus a two-phase scene
(Rayleigh-Taylor, always general) at a similar particle count for reference.

    python benchmarks/two_phase_cost.py            # 1,600 and 14,273 particles
    python benchmarks/two_phase_cost.py --quick    # 1,600 only

Prints a table and writes benchmarks/results/two_phase_cost.nc (one row per case).
The cases of one size are stepped in turn, one step each per round, so that they share
whatever load the machine has. Timings are medians (and the fastest) over the measured
steps after warm-up steps; the viscous-term time is the step's Morris operator alone on
the last step's pairs (the fastest of 10 interleaved calls).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import xarray as xr

from sphlab import config as C
from sphlab import operators as op
from sphlab.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "two_phase_cost.nc"

UNITS = {"n_particles": "1", "uniform_path": "1", "gravity_assembled": "1",
         "step_seconds": "s", "step_seconds_min": "s", "operator_seconds": "s",
         "solver_seconds": "s", "neighbour_seconds": "s", "viscous_seconds": "s",
         "solver_iterations": "1"}
LONG_NAMES = {
    "n_particles": "particles",
    "uniform_path": "1: uniform-property fast path",
    "gravity_assembled": "1: the step adds a body force",
    "step_seconds": "median wall time of a step",
    "step_seconds_min": "fastest step",
    "operator_seconds": "median wall time of the SPH operators and PPE assembly",
    "solver_seconds": "median wall time of the pressure solve (set-up included)",
    "neighbour_seconds": "median wall time of the neighbour search",
    "viscous_seconds": "wall time of the Morris viscous term alone (the step's operator, "
                       "fastest of 10 calls)",
    "solver_iterations": "median solver iterations",
}


def viscous_seconds(sim: Simulation) -> float:
    """Wall time of one evaluation of the viscous term as the step computes it (the fused
    pair-list operator when the stepper has one, else the reference-path method)."""
    st = sim.stepper
    v = sim.state.v
    plist = getattr(st, "plist", None)
    t0 = time.perf_counter()
    if plist is not None and hasattr(op, "morris_viscosity_pairs"):
        eta2 = st.num.viscosity_eta * st.h**2
        op.morris_viscosity_pairs(plist, op.velocity_components(plist, v), st.m, st.rho,
                                  st.mu, eta2, uniform=st.uniform)
    else:
        st.viscous_acceleration(st.pairs(sim.state.x), v)
    return time.perf_counter() - t0


def measure(cases: list[tuple[str, str, dict]], steps: int, warmup: int
            ) -> list[dict]:
    """Step the cases in turn (one step each per round) and time them."""
    sims = []
    for _, config, over in cases:
        cfg = C.load(ROOT / "configs" / config, {"time.t_end": 1000.0, **over})
        sims.append(Simulation(cfg))
    reps: list[list] = [[] for _ in sims]
    for k in range(warmup + steps):
        for c, sim in enumerate(sims):
            rep = sim.stepper.step(sim.state)
            if k >= warmup:
                reps[c].append(rep)
    visc: list[list[float]] = [[] for _ in sims]
    for _ in range(10):
        for c, sim in enumerate(sims):
            visc[c].append(viscous_seconds(sim))
    rows = []
    for c, sim in enumerate(sims):
        st = sim.stepper
        r = reps[c]

        def med(name: str, r=r) -> float:
            return float(np.median([getattr(x, name) for x in r]))

        rows.append({
            "case": cases[c][0], "n_particles": sim.setup.n, "uniform_path": int(st.uniform),
            "gravity_assembled": int(st.gravity is not None),
            "step_seconds": med("step_seconds"),
            "step_seconds_min": float(np.min([x.step_seconds for x in r])),
            "operator_seconds": med("operator_seconds"),
            "solver_seconds": med("solver_seconds") + med("setup_seconds"),
            "neighbour_seconds": med("neighbour_seconds"),
            "viscous_seconds": float(np.min(visc[c])),
            "solver_iterations": med("solver_iterations")})
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,600 particles only")
    ap.add_argument("--steps", type=int, default=10, help="measured steps per case")
    ap.add_argument("--warmup", type=int, default=3, help="unmeasured steps first")
    ap.add_argument("-o", "--output", default=str(OUT))
    args = ap.parse_args(argv)
    sizes = [1600] if args.quick else [1600, 14273]
    rows = []
    for n in sizes:
        n_rt = 1200 if n == 1600 else 12400
        group = [(f"spindown N={n} two_phase={mode}", "vortex_spindown.yaml",
                  {"particles.n": n, "scene.placement": "lattice", "numerics.two_phase": mode})
                 for mode in ("auto", "always")]
        group.append((f"rayleigh_taylor N={n_rt} (two phases)", "rayleigh_taylor.yaml",
                      {"particles.n": n_rt, "scene.placement": "lattice"}))
        rows += measure(group, args.steps, args.warmup)

    head = (f"{'case':42s} {'N':>6s} {'path':>8s} {'step ms':>8s} {'min ms':>8s} "
            f"{'ops ms':>8s} {'solve ms':>8s} {'visc ms':>8s} {'iters':>6s}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['case']:42s} {r['n_particles']:6d} "
              f"{'uniform' if r['uniform_path'] else 'general':>8s} "
              f"{1e3 * r['step_seconds']:8.1f} {1e3 * r['step_seconds_min']:8.1f} "
              f"{1e3 * r['operator_seconds']:8.1f} {1e3 * r['solver_seconds']:8.1f} "
              f"{1e3 * r['viscous_seconds']:8.2f} {r['solver_iterations']:6.0f}")
    for n in sizes:
        a = next(r for r in rows if r["case"] == f"spindown N={n} two_phase=auto")
        b = next(r for r in rows if r["case"] == f"spindown N={n} two_phase=always")

        def saved(key: str, a=a, b=b) -> float:
            return 100.0 * (1.0 - a[key] / b[key])

        print(f"N={n}: the uniform path saves {saved('step_seconds'):.1f}% of the median "
              f"step ({saved('step_seconds_min'):.1f}% of the fastest), "
              f"{saved('operator_seconds'):.1f}% of the operators, "
              f"{saved('viscous_seconds'):.1f}% of the viscous term")
    ds = xr.Dataset({k: xr.Variable("case", np.array([r[k] for r in rows]),
                                    {"units": UNITS[k], "long_name": LONG_NAMES[k]})
                     for k in UNITS},
                    coords={"case": [r["case"] for r in rows]},
                    attrs={"title": "sphlab: cost of the general two-phase path",
                           "steps": args.steps, "warmup": args.warmup})
    from sphlab.output import write_atomic

    out = write_atomic(ds, Path(args.output))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
