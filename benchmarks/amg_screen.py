"""AMG variants on the spin-down's captured PPE systems (issue 15, item 2: iterations flat in N).

    python benchmarks/amg_screen.py --capture 4000,16000,64000,256000
    python benchmarks/amg_screen.py --screen 4000,64000,256000 [--variants a,b,...]

``--capture``: the spin-down on its relaxed Poisson-disk start (``configs/vortex_spindown.yaml``'s
scene, spatial order, dt at the chapter's CFL number as ``step_cost.py --part scaling``), 3
steps with the configs' solver, then the 4th step's pressure system (K, f, the null space, the
step's initial guess x0) is saved under ``out/amg_systems/ppe_<N>.npz`` (one process per N).

``--screen``: for each system and variant, a fresh ``pyamg_rs`` solver (CG, the compiled solve
where it applies) with the variant's keywords: the hierarchy's build time, operator and grid
complexity, levels, CG iterations from zero and from the step's x0 (both with a hierarchy of K
itself, the 4th step's), and the CPU time of a solve from zero (the minimum of ``--repeats``).
Variants are keyword sets of :class:`sphlab_plugins.solvers.PyAMGRugeStuben` (``VARIANTS``);
one process per N, one BLAS thread. Results: a table on stdout and
``benchmarks/results/amg_screen.nc``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SYSTEMS = ROOT / "out" / "amg_systems"
RESULTS = HERE / "results"

FB = {"sweep": "forward_backward"}
#: keyword sets of pyamg_rs (all with the configs' forward/backward sweeps, CG)
VARIANTS: dict[str, dict] = {
    "V": {**FB},  # configs/vortex_spindown.yaml
    "W": {**FB, "cycle": "W"},
}
#: pyamg.ruge_stuben_solver arguments of screen-only variants (the hierarchy built with
#: these instead of the plugin's own choice; smoothers and coarse solver the plugin's)
RS_ARGS: dict[str, dict] = {}


def _rs(name: str, strength=("classical", {"theta": 0.25}),
        CF=("RS", {"second_pass": True}), interpolation="classical", iterations: int = 1,
        **kw) -> None:
    VARIANTS[name] = {**FB, **kw}
    RS_ARGS[name] = {"strength": strength, "CF": CF, "interpolation": interpolation,
                     "iterations": iterations}


# the plugin's own keywords: the strength threshold theta and the coarsest size
for _t in (0.0, 0.02, 0.05, 0.08, 0.1, 0.12, 0.15, 0.35, 0.5):
    VARIANTS[f"theta{_t}"] = {**FB, "theta": _t}
VARIANTS["mc300"] = {**FB, "max_coarse": 300}
for _t, _m in ((0.02, 300), (0.05, 100), (0.05, 300), (0.05, 1000), (0.08, 300),
               (0.1, 300)):
    VARIANTS[f"theta{_t}_mc{_m}"] = {**FB, "theta": _t, "max_coarse": _m}
VARIANTS["theta0.05_W"] = {**FB, "theta": 0.05, "cycle": "W"}
# smoothed aggregation (pyamg_cg: CG, symmetric strength 0.0, block Gauss-Seidel; here
# with the forward/backward sweeps), and with the SA strength thresholds pyamg suggests
VARIANTS["sa"] = {**FB, "_cls": "pyamg_cg"}
VARIANTS["sa_mc300"] = {**FB, "_cls": "pyamg_cg", "max_coarse": 300}
# pyamg's other choices (screen only): interpolation, C/F splitting, sweeps, strength
_rs("unmodified", interpolation=("classical", {"modified": False}))
_rs("direct", interpolation="direct")
_rs("first_unmodified", CF=("RS", {"second_pass": False}),
    interpolation=("classical", {"modified": False}))
for _cf in ("PMIS", "PMISc", "CLJP", "CLJPc"):
    _rs(_cf, CF=_cf)
_rs("V22", iterations=2)
_rs("sym_strength", strength=("symmetric", {"theta": 0.25}))
_rs("theta0.1_CLJPc", strength=("classical", {"theta": 0.1}), CF="CLJPc")
_rs("theta0.1_unmod", strength=("classical", {"theta": 0.1}),
    interpolation=("classical", {"modified": False}))
_rs("theta0.05_V22", strength=("classical", {"theta": 0.05}), iterations=2)


def capture(n: int) -> None:
    sys.path.insert(0, str(HERE))
    import scipy.sparse as sp
    from step_cost import VARIANTS as SV
    from step_cost import _simulation, cfl_dt

    sim = _simulation(n, SV["pyamg_rs_fb"], dt=cfl_dt(n), placement="poisson_disk")
    st = sim.stepper
    got = {}
    orig = st.solver.solve

    def spy(K, f, x0=None, nullspace=None):
        got.update(K=K.copy(), f=np.array(f), x0=None if x0 is None else np.array(x0),
                   null=None if nullspace is None else np.array(nullspace))
        return orig(K, f, x0=x0, nullspace=nullspace)

    st.solver.solve = spy
    for _ in range(4):
        st.step(sim.state)
    SYSTEMS.mkdir(parents=True, exist_ok=True)
    K = sp.csr_matrix(got["K"])
    np.savez(SYSTEMS / f"ppe_{sim.setup.n}.npz", data=K.data, indices=K.indices,
             indptr=K.indptr, shape=np.array(K.shape), f=got["f"],
             x0=got["x0"] if got["x0"] is not None else np.zeros(0),
             null=got["null"] if got["null"] is not None else np.zeros(0),
             requested=np.array(n))
    print(json.dumps({"n": int(sim.setup.n), "nnz": int(K.nnz)}))


def load(n: int):
    import scipy.sparse as sp

    z = np.load(SYSTEMS / f"ppe_{n}.npz")
    K = sp.csr_matrix((z["data"], z["indices"], z["indptr"]), shape=tuple(z["shape"]))
    x0 = z["x0"] if z["x0"].size else None
    null = z["null"] if z["null"].size else None
    return K, z["f"], x0, null


def _builder(s, args: dict):
    import pyamg
    from sphlab_plugins import solvers as S

    args = dict(args)
    iterations = args.pop("iterations")

    def build(A):
        pre, post = S._smoothers(s.smoother, s.sweep, s.omega)
        if iterations != 1:
            pre = (pre[0], {**pre[1], "iterations": iterations})
            post = (post[0], {**post[1], "iterations": iterations})
        return pyamg.ruge_stuben_solver(A, presmoother=pre, postsmoother=post,
                                        max_coarse=s.max_coarse,
                                        coarse_solver=S._coarse_solver(A), **args)
    return build


def screen_one(n: int, names: list[str], repeats: int) -> list[dict]:
    from sphlab_plugins import solvers as S

    from sphlab.stepper import blas_threads

    K, f, x0, null = load(n)
    out = []
    with blas_threads(1):
        for name in names:
            kw = dict(VARIANTS[name])
            cls = S.PyAMGCG if kw.pop("_cls", "pyamg_rs") == "pyamg_cg" else S.PyAMGRugeStuben
            s = cls(**kw)
            if name in RS_ARGS:
                s._build = _builder(s, RS_ARGS[name])
            np.random.seed(0)
            c0 = time.process_time()
            s.setup(K)
            build = time.process_time() - c0
            ml = s._ml
            times = []
            its0 = None
            for _ in range(repeats):
                c0 = time.process_time()
                _, info = s.solve(K, f, nullspace=null)
                times.append(time.process_time() - c0)
                its0 = info.iterations
                assert info.converged, (name, n, info)
            _, winfo = s.solve(K, f, x0=x0, nullspace=null)
            out.append({"n": n, "variant": name, "levels": len(ml.levels),
                        "op_complexity": float(ml.operator_complexity()),
                        "grid_complexity": float(ml.grid_complexity()),
                        "build_cpu": build, "its_zero": int(its0),
                        "its_warm": int(winfo.iterations), "solve_cpu": float(min(times)),
                        "per_iteration_cpu": float(min(times)) / max(int(its0), 1),
                        "engine": s.engine_used, "fallback": s.engine_fallback or ""})
            r = out[-1]
            print(f"# {n:>8,d} {name:<22s} its {r['its_zero']:>3d} / {r['its_warm']:>3d} "
                  f"oc {r['op_complexity']:.3f} lv {r['levels']:>2d} "
                  f"build {r['build_cpu'] * 1e3:8.1f} solve {r['solve_cpu'] * 1e3:8.1f} ms "
                  f"{r['engine']}", file=sys.stderr, flush=True)
    return out


def report(rows: list[dict], names: list[str], sizes: list[int],
           stem: str = "amg_screen") -> None:
    import xarray as xr

    def fit(n, t):
        return float(np.polyfit(np.log(n), np.log(t), 1)[0])

    print(f"\n{'variant':<22s} " + " ".join(f"{n:>20,d}" for n in sizes)
          + "   its spread  solve exp")
    print(f"{'':<22s} " + " ".join(f"{'its0/warm oc ms':>20s}" for _ in sizes))
    fields = ("its_zero", "its_warm", "op_complexity", "grid_complexity", "levels",
              "build_cpu", "solve_cpu", "per_iteration_cpu")
    arr = {k: np.full((len(names), len(sizes)), np.nan) for k in fields}
    for r in rows:
        i, j = names.index(r["variant"]), sizes.index(r["n"])
        for k in fields:
            arr[k][i, j] = r[k]
    for i, name in enumerate(names):
        cells = [f"{int(arr['its_zero'][i, j]):>3d}/{int(arr['its_warm'][i, j]):>2d} "
                 f"{arr['op_complexity'][i, j]:.2f} {arr['solve_cpu'][i, j] * 1e3:7.1f}"
                 for j in range(len(sizes))]
        its = arr["its_zero"][i]
        spread = (its.max() - its.min()) / its.min() * 100
        e = fit(np.array(sizes, float), arr["solve_cpu"][i]) if len(sizes) > 1 else np.nan
        print(f"{name:<22s} " + " ".join(f"{c:>20s}" for c in cells)
              + f"   {spread:5.0f} %    N^{e:.3f}")
    ds = xr.Dataset({k: (("variant", "n"), v) for k, v in arr.items()},
                    coords={"variant": names, "n": sizes},
                    attrs={"title": "AMG variants on the spin-down's PPE "
                                    "(benchmarks/amg_screen.py)",
                           "systems": "4th step of the relaxed Poisson-disk start, CFL dt",
                           "variants": json.dumps({k: VARIANTS[k] for k in names}),
                           "note": "CPU seconds, one BLAS thread, shared machine; "
                                   "its_warm from the step's own x0 with a fresh hierarchy"})
    RESULTS.mkdir(exist_ok=True)
    path = RESULTS / f"{stem}.nc"
    ds.to_netcdf(path)
    print(f"\nwrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--capture", type=str, default="")
    ap.add_argument("--screen", type=str, default="")
    ap.add_argument("--variants", type=str, default=",".join(VARIANTS))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--stem", default="amg_screen", help="the results file's name")
    ap.add_argument("--child", type=int, default=0)
    ap.add_argument("--child-capture", type=int, default=0)
    a = ap.parse_args()
    names = [v for v in a.variants.split(",") if v]
    for v in names:
        if v not in VARIANTS:
            raise SystemExit(f"unknown variant {v!r}; known: {', '.join(VARIANTS)}")
    if a.child_capture:
        capture(a.child_capture)
        return
    if a.child:
        print(json.dumps(screen_one(a.child, names, a.repeats)))
        return
    for n in [int(x) for x in a.capture.split(",") if x]:
        r = subprocess.run([sys.executable, __file__, "--child-capture", str(n)],
                           cwd=ROOT, capture_output=True, text=True)
        if r.returncode:
            print(r.stderr[-3000:], file=sys.stderr)
            raise SystemExit(f"capture N={n} failed")
        print(r.stdout.strip().splitlines()[-1], flush=True)
    sizes = [int(x) for x in a.screen.split(",") if x]
    if not sizes:
        return
    rows: list[dict] = []
    actual = []
    for n in sizes:
        found = sorted(SYSTEMS.glob("ppe_*.npz"))
        match = [p for p in found if int(np.load(p)["requested"]) == n]
        m = int(match[0].stem.split("_")[1]) if match else n
        actual.append(m)
        r = subprocess.run([sys.executable, __file__, "--child", str(m), "--variants",
                            ",".join(names), "--repeats", str(a.repeats)], cwd=ROOT,
                           stdout=subprocess.PIPE, text=True)
        if r.returncode:
            raise SystemExit(f"screen N={m} failed")
        rows += json.loads(r.stdout.strip().splitlines()[-1])
    report(rows, names, actual, a.stem)


if __name__ == "__main__":
    main()
