"""Taylor-Green convergence of the time schemes (issue 17 item 4, session 11): the L1
error at t_end against the particle count for each (operators, time.scheme) family of
run datasets, the observed orders between neighbours and over the whole range, a log-log
figure and a results dataset.

    python benchmarks/tg_scheme_convergence.py out/s11_tg/rich*.nc out/s11_tg/d*.nc \
        --extra "default:625:1e-3:0.00952:7.2" --extra "default:2500:1e-3:0.01367:14.4"

``--extra FAMILY:N:DT:L1:CPU_MS`` adds a row measured earlier (its run file gone; L1 as a
fraction). CPU ms a step comes from each run's ``/usr/bin/time`` line in the log beside
it (``taylor_green_table.cpu_per_step``; NaN without one), and the median wall ms a step
from the dataset.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import xarray as xr

sys.path.insert(0, str(Path(__file__).resolve().parent))
from taylor_green_table import cpu_per_step, operators  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def family(ds: xr.Dataset) -> str:
    scheme = ds.attrs.get("time_scheme", "first_order")
    ops = operators(ds)
    name = ("two-scale consistent" if "viscous_term=consistent_two_scale" in ops else
            "consistent" if "viscous_term=consistent" in ops else "default")
    return f"{name}, {scheme}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--extra", action="append", default=[],
                    help="FAMILY:N:DT:L1:CPU_MS, a row measured earlier")
    ap.add_argument("--figure", type=Path,
                    default=ROOT / "docs" / "figures" / "taylor_green_schemes.png")
    ap.add_argument("--results", type=Path,
                    default=ROOT / "benchmarks" / "results" / "tg_scheme_convergence.nc")
    args = ap.parse_args(argv)
    rows = []
    for path in args.runs:
        ds = xr.open_dataset(path)
        if ds.attrs.get("status") != "ok":
            print(f"{path}: status {ds.attrs.get('status')}, skipped")
            continue
        rows.append((family(ds), int(ds.attrs["n_particles"]), float(ds.attrs["dt"]),
                     float(ds.attrs["metric_l1_error"]),
                     cpu_per_step(path, int(ds.attrs["n_steps"])) or np.nan,
                     1e3 * float(ds.attrs.get("median_step_seconds", np.nan))))
    for e in args.extra:
        fam, n, dt, l1, cpu = e.split(":")
        rows.append((fam, int(n), float(dt), float(l1), float(cpu), np.nan))
    rows.sort()
    fams = sorted({r[0] for r in rows})
    print("| family | N | dt | L1 at t_end (%) | order from the previous N | CPU ms a step "
          "| median wall ms a step |")
    print("|---|---|---|---|---|---|---|")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    orders = {}
    for fam in fams:
        fr = [r for r in rows if r[0] == fam]
        n = np.array([r[1] for r in fr], float)
        e = np.array([r[3] for r in fr])
        for k, r in enumerate(fr):
            o = (np.log(e[k - 1] / e[k]) / np.log(np.sqrt(n[k] / n[k - 1]))) if k else np.nan
            print(f"| {fam} | {r[1]} | {r[2]:g} | {100 * r[3]:.4f} | "
                  f"{'' if k == 0 else f'{o:.2f}'} | {r[4]:.1f} | {r[5]:.1f} |")
        if len(fr) > 1:
            orders[fam] = float(-np.polyfit(np.log(np.sqrt(n)), np.log(e), 1)[0])
        ax.loglog(np.sqrt(n), 100 * e, "o-", label=f"{fam} (fit order {orders.get(fam, 0):.2f})")
    ref = np.array([25.0, 200.0])
    ax.loglog(ref, 2.5 * (ref / 25.0) ** -1.5, "k:", lw=1, label="order 1.5")
    ax.axhline(0.05, color="0.5", lw=0.8, ls="--", label="issue 17: 0.05 % at 200^2")
    ax.set_xlabel("particles per side")
    ax.set_ylabel("relative L1 velocity error at t = 2 (%)")
    ax.set_title("Taylor-Green Re 100: time scheme and operators", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    args.figure.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=130)
    print(f"wrote {args.figure}")
    for fam, o in orders.items():
        print(f"{fam}: fitted order {o:.2f} over its N")
    from sphlab.output import write_atomic

    ds = xr.Dataset(
        {"l1_error": ("run", [r[3] for r in rows], {"units": "1"}),
         "n_particles": ("run", [r[1] for r in rows]),
         "dt": ("run", [r[2] for r in rows], {"units": "s"}),
         "cpu_ms_per_step": ("run", [r[4] for r in rows], {"units": "ms"}),
         "median_wall_ms_per_step": ("run", [r[5] for r in rows], {"units": "ms"})},
        coords={"family": ("run", [r[0] for r in rows])},
        attrs={"title": "Taylor-Green convergence by time scheme "
                        "(benchmarks/tg_scheme_convergence.py)",
               **{f"fitted_order_{k.replace(', ', '_')}": v for k, v in orders.items()}})
    write_atomic(ds, args.results)
    print(f"wrote {args.results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
