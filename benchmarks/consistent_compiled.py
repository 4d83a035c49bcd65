"""Cost of the consistent operators, numpy form against the compiled one
(sphlab.consistent_loops; docs/operators.md, session 11).

    SPHLAB_THREADS=1 nice -n 19 python benchmarks/consistent_compiled.py      # 100^2
    python benchmarks/consistent_compiled.py --n 40000 --steps 20             # 200^2

The Taylor-Green config with the consistent set (``numerics.viscous_term: consistent``,
``gradient_correction: renormalised``, viscosity_eta 0, dt 2.5e-4), one thread.

Part 1, the calls alone on the directed pairs of the step's pair list (CPU time,
time.process_time, the minimum of ``--repeats`` taken in turn): the Fatehi-Manzari
coefficients (numpy / compiled), the consistent viscous term (numpy / compiled),
``PairList.directed()``, directed() + the compiled term, and the compiled term on the
pair list's undirected pairs (``correction.consistent_viscosity_pairs``).

Part 2, whole steps taken in turn (CPU per step, median and minimum after two): ``old``
(the viscous term's numpy form), ``new`` (compiled, on ``plist.directed()``: what the
stepper calls today), ``plist`` (compiled on the pair list: the stepper's one-line change,
emulated here) and ``default`` (the default operators: Morris viscosity, no correction).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from sphlab import consistent_loops as CL
from sphlab import correction, pairloops, registry
from sphlab.config import load
from sphlab.simulation import Simulation

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "reference" / "taylor_green.yaml"
CONSISTENT = {"numerics.viscous_term": "consistent",
              "numerics.gradient_correction": "renormalised"}


def _sim(n: int, consistent: bool = True) -> Simulation:
    over = {"numerics.viscosity_eta": 0.0, "particles.n": n, "time.dt": 2.5e-4}
    return Simulation(load(CONFIG, {**over, **(CONSISTENT if consistent else {})}))


def _cpu(f) -> float:
    t = time.process_time()
    f()
    return time.process_time() - t


def calls(n: int, repeats: int) -> None:
    sim = _sim(n)
    st = sim.stepper
    st.step(sim.state)
    pl = st.plist
    pairs = pl.directed()
    v = sim.state.v
    v_all = pairs.images.velocity(v)
    m_all, rho_all, mu_all = (st._all(pairs, q) for q in (st.m, st.rho, st.mu))
    lap = registry.create("laplacians", "fatehi_manzari")
    cmax = lap.max_condition
    visc = correction.consistent_viscosity
    jobs = {
        "coefficients, numpy": lambda: lap._coefficients_numpy(pairs, m_all, rho_all),
        "coefficients, compiled": lambda: CL.coefficients(pairs, m_all, rho_all, cmax),
        "viscous term, numpy": lambda: visc(pairs, v_all, m_all, rho_all, mu_all,
                                            backend="numpy"),
        "viscous term, compiled": lambda: visc(pairs, v_all, m_all, rho_all, mu_all,
                                               backend="numba"),
        "PairList.directed()": pl.directed,
        "directed() + compiled term": lambda: visc(pl.directed(), v_all, m_all, rho_all,
                                                   mu_all, backend="numba"),
        "compiled term on the pair list": lambda: correction.consistent_viscosity_pairs(
            pl, v, st.m, st.rho, st.mu),
    }
    for f in jobs.values():
        f()
    best = dict.fromkeys(jobs, np.inf)
    for _ in range(repeats):
        for k, f in jobs.items():
            best[k] = min(best[k], _cpu(f))
    print(f"N = {st.setup.n}: {len(pairs.i)} directed pairs, {pl.n_pairs} candidates; "
          f"CPU ms, min of {repeats}")
    for k, t in best.items():
        print(f"  {k:32s} {1e3 * t:8.2f}")
    a0 = lap._coefficients_numpy(pairs, m_all, rho_all)
    a1, bad = CL.coefficients(pairs, m_all, rho_all, cmax)
    r0 = visc(pairs, v_all, m_all, rho_all, mu_all, backend="numpy")
    r1 = correction.consistent_viscosity_pairs(pl, v, st.m, st.rho, st.mu)
    print(f"  coefficients: max|diff| / max|a| = "
          f"{np.max(np.abs(a1 - a0)) / np.max(np.abs(a0)):.1e}, fallback rows "
          f"{lap.n_fallback} / {int(np.count_nonzero(bad))}; viscous term (pair list): "
          f"{np.max(np.abs(r1 - r0)) / np.max(np.abs(r0)):.1e}")


def steps(n: int, n_steps: int, modes: list[str]) -> None:
    orig = correction.consistent_viscosity

    def numpy_form(*a, **k):
        k["backend"] = "numpy"
        return orig(*a, **k)

    sims = {m: _sim(n, consistent=m != "default") for m in modes}
    if "plist" in sims:  # the stepper's one-line change, emulated
        st = sims["plist"].stepper
        st.plist.directed = lambda: None
        st.viscous_acceleration = lambda pairs, v, st=st: (
            correction.consistent_viscosity_pairs(st.plist, v, st.m, st.rho, st.mu,
                                                  backend=st.num.pair_backend))
    cpu = {m: [] for m in sims}
    try:
        for _ in range(n_steps):
            for m, sim in sims.items():
                correction.consistent_viscosity = numpy_form if m == "old" else orig
                cpu[m].append(_cpu(lambda sim=sim: sim.stepper.step(sim.state)))
    finally:
        correction.consistent_viscosity = orig
    print(f"N = {n}, {n_steps} steps each, in turn; CPU ms per step (after two)")
    for m in sims:
        c = 1e3 * np.array(cpu[m][2:])
        print(f"  {m:8s} median {np.median(c):7.1f}  min {c.min():7.1f}")
    cons = [m for m in modes if m != "default"]
    for m in cons[1:]:
        d = np.max(np.abs(sims[m].state.v - sims[cons[0]].state.v))
        print(f"  max |v_{m} - v_{cons[0]}| / max|v| = "
              f"{d / np.max(np.abs(sims[cons[0]].state.v)):.1e}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=10000)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--modes", default="old,new,plist,default")
    ap.add_argument("--part", choices=("all", "calls", "steps"), default="all")
    args = ap.parse_args()
    pairloops.set_threads(pairloops.resolve_threads())
    if args.part in ("all", "calls"):
        calls(args.n, args.repeats)
    if args.part in ("all", "steps"):
        steps(args.n, args.steps, args.modes.split(","))


if __name__ == "__main__":
    main()
