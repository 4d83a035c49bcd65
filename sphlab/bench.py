"""``sphlab bench``: run a comparison study and store it as one xarray dataset.

A study (see :mod:`sphlab.study`, docs/bench.md) is validated as a whole, then its
reference runs and its cases run in parallel: one worker process per case on this
machine (a crash or a time limit stays with its case), or tasks on a Dask distributed
cluster (``--scheduler``). Every case writes its run dataset ``DIR/cases/<case-id>.nc``;
a rerun skips the cases already finished. At the end the metrics of every case are
gathered into ``DIR/study.nc`` (one dimension per axis plus ``problem``), a table is
printed and the figures are drawn (Pareto fronts of error against cost, convergence,
stability maps).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import datetime
import itertools
import math
import multiprocessing as mp
import multiprocessing.connection
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr
import yaml

from . import config as C
from .reference import (
    ReferencePlan,
    case_errors,
    error_mode,
    exact_error,
    observed_order,
    plan_references,
    reference_variables,
)
from .study import Study, load_study

__all__ = ["main", "run_study", "execute_case", "assemble", "format_table",
           "study_figures", "is_finished"]

EXIT_OK, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 2, 130
STATUSES = ("ok", "diverged", "failed")


# --------------------------------------------------------------------------- time limit
class TimeLimitExceeded(KeyboardInterrupt):
    """Raised inside a case when its time limit is reached. A KeyboardInterrupt, so that
    :meth:`Simulation.run` stops cleanly between steps and keeps what it recorded."""


class _TimeLimit:
    """Context manager: raise :class:`TimeLimitExceeded` in this thread after ``seconds``.

    In the main thread of a process it uses ``SIGALRM``; in any other thread (a Dask
    worker's) a timer thread sets an asynchronous exception on the running thread
    (``PyThreadState_SetAsyncExc``). Either way the exception arrives between Python
    bytecodes, so a long C call finishes first.
    """

    def __init__(self, seconds: float | None) -> None:
        self.seconds = seconds
        self.fired = False
        self._timer: threading.Timer | None = None
        self._lock = threading.Lock()
        self._armed = False
        self._old = None

    def _fire_signal(self, signum, frame):
        if self._armed:
            self.fired = True
            raise TimeLimitExceeded(f"time limit ({self.seconds:g} s)")

    def _fire_thread(self, tid: int) -> None:
        with self._lock:
            if not self._armed:
                return
            self.fired = True
            ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(tid),
                                                       ctypes.py_object(TimeLimitExceeded))

    def __enter__(self) -> _TimeLimit:
        if not self.seconds:
            return self
        self._armed = True
        if threading.current_thread() is threading.main_thread() and hasattr(signal,
                                                                              "setitimer"):
            self._old = signal.signal(signal.SIGALRM, self._fire_signal)
            signal.setitimer(signal.ITIMER_REAL, float(self.seconds))
        else:
            self._timer = threading.Timer(float(self.seconds), self._fire_thread,
                                          args=(threading.get_ident(),))
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc) -> bool:
        with self._lock:
            self._armed = False
        if self._timer is not None:
            self._timer.cancel()
        elif self.seconds and self._old is not None:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, self._old)
        return False


# --------------------------------------------------------------------------- one case
def _stub_dataset(cfg: Any, reason: str, wall: float) -> xr.Dataset:
    """The run dataset of a case that produced nothing (crash before the first step)."""
    from .output import versions

    return xr.Dataset(attrs={
        "Conventions": "CF-1.8", "title": f"sphlab run: {cfg.scene.name} (failed)",
        "status": "failed", "status_reason": reason, "config": C.to_yaml(cfg),
        "n_particles": int(cfg.particles.n), "n_steps": 0, "dt": float(cfg.time.dt),
        "wall_seconds": float(wall), "median_step_seconds": math.nan, **versions()})


def execute_case(spec: dict) -> xr.Dataset:
    """Run one case (or reference) described by a plain mapping; returns its run dataset.

    ``spec`` holds ``raw`` (the run configuration), ``overrides`` (dotted keys), ``quick``,
    ``time_limit`` (seconds or None) and ``attrs`` (added to the dataset). A case that
    raises, or runs past its time limit, is returned as ``status = failed`` with the
    reason; a Ctrl-C (not the time limit) propagates as KeyboardInterrupt.
    """
    from .simulation import Simulation

    cfg = C.resolve(spec["raw"], spec["overrides"], quick=spec["quick"])
    limit = spec.get("time_limit")
    t0 = time.perf_counter()
    sim = None
    status = None
    reason: str | None = None
    timer = _TimeLimit(limit)
    try:
        with timer:
            sim = Simulation(cfg)
            status = sim.run(progress=False)
    except TimeLimitExceeded:
        if status is None:
            reason = f"time limit ({limit:g} s)"
    except Exception as exc:  # a crashing case is recorded, the study goes on
        reason = f"{type(exc).__name__}: {exc}"
    if status is not None and status.status == "interrupted":
        if not timer.fired:
            raise KeyboardInterrupt
        reason = f"time limit ({limit:g} s)"
    ds = None
    if sim is not None:
        try:
            ds = sim.dataset()
        except Exception as exc:
            reason = reason or f"writing the dataset: {type(exc).__name__}: {exc}"
    wall = time.perf_counter() - t0
    if ds is None:
        ds = _stub_dataset(cfg, reason or "no dataset", wall)
    if reason is not None:
        ds.attrs["status"] = "failed"
        ds.attrs["status_reason"] = reason
    ds.attrs.update(spec.get("attrs", {}))
    ds.attrs["case_seconds_limit"] = float(limit) if limit else 0.0
    ds.attrs["case_wall_seconds"] = float(wall)
    return ds


def _child_main(spec: dict) -> None:
    """Entry point of a worker process: run the case and write its dataset."""
    from .output import write_atomic

    try:
        ds = execute_case(spec)
        write_atomic(ds, spec["path"])
    except KeyboardInterrupt:
        os._exit(EXIT_INTERRUPTED)
    except BaseException:
        traceback.print_exc()
        sys.stderr.flush()
        os._exit(1)


def _dask_task(spec: dict) -> xr.Dataset:
    """Task run on a Dask worker: the case's run dataset, loaded into memory."""
    return execute_case(spec).load()


def is_finished(path: Path, config_hash: str, time_limit: float | None) -> bool:
    """A case is finished when its dataset is readable, has a status and was made from the
    same resolved configuration (a case stopped by a smaller time limit is not)."""
    if not path.is_file():
        return False
    try:
        with xr.open_dataset(path) as ds:
            attrs = dict(ds.attrs)
    except Exception:
        return False
    if attrs.get("status") not in STATUSES or attrs.get("case_hash") != config_hash:
        return False
    if str(attrs.get("status_reason", "")).startswith("time limit"):
        old = float(attrs.get("case_seconds_limit", 0.0) or 0.0)
        if not time_limit or time_limit > old:
            return False
    return True


# --------------------------------------------------------------------------- executors
def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except (ValueError, TypeError):
        return str(-code)


def run_local(jobs: list[dict], workers: int, on_done: Callable[[dict, str | None], None]
              ) -> None:
    """Run jobs in at most ``workers`` processes, one fresh process per job.

    ``on_done(spec, failure)`` is called as each finishes, with ``failure`` None when
    the process wrote its dataset, else a reason (the process died, or was killed past
    its hard time limit: 1.25 x the limit + 30 s, when the soft limit did not stop it).
    """
    methods = mp.get_all_start_methods()
    ctx = mp.get_context("fork" if "fork" in methods else "spawn")
    queue = deque(jobs)
    running: dict[Any, tuple[Any, dict, float]] = {}
    try:
        while queue or running:
            while queue and len(running) < workers:
                spec = queue.popleft()
                p = ctx.Process(target=_child_main, args=(spec,),
                                name=f"sphlab-{spec['case_id']}"[:60])
                p.start()
                running[p.sentinel] = (p, spec, time.monotonic())
            ready = mp.connection.wait(list(running), timeout=1.0)
            for s in ready:
                p, spec, _ = running.pop(s)
                p.join()
                code = p.exitcode
                if code == EXIT_INTERRUPTED:
                    raise KeyboardInterrupt
                if code == 0 and Path(spec["path"]).is_file():
                    on_done(spec, None)
                elif code is not None and code < 0:
                    on_done(spec, f"worker process killed by {_signal_name(code)}")
                else:
                    on_done(spec, f"worker process died (exit code {code})")
            now = time.monotonic()
            for s, (p, spec, t0) in list(running.items()):
                lim = spec.get("time_limit")
                if lim and now - t0 > 1.25 * lim + 30.0:
                    p.kill()
                    p.join()
                    running.pop(s)
                    on_done(spec, f"time limit ({lim:g} s; killed after {now - t0:.0f} s)")
    except BaseException:
        for p, _, _ in running.values():
            p.terminate()
        for p, _, _ in running.values():
            p.join(5)
        raise


def run_dask(jobs: list[dict], client: Any,
             on_done: Callable[[dict, str | None, xr.Dataset | None], None]) -> None:
    """Submit every job to a Dask distributed client; results come back as datasets."""
    from distributed import as_completed

    futures = {}
    stamp = f"{time.time():.0f}"
    for spec in jobs:
        fut = client.submit(_dask_task, spec, pure=False, retries=0,
                            priority=10 if spec["kind"] == "reference" else 0,
                            key=f"sphlab-{spec['case_id']}-{stamp}")
        futures[fut] = spec
    for fut in as_completed(list(futures), loop=client.loop):
        spec = futures[fut]
        try:
            ds = fut.result()
        except Exception as exc:
            on_done(spec, f"Dask task failed: {type(exc).__name__}: {exc}", None)
            continue
        on_done(spec, None, ds)


# --------------------------------------------------------------------------- assembly
def _float(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def case_summary(ds: xr.Dataset) -> dict[str, Any]:
    """Cost, solver and conservation metrics of one run dataset."""
    a = ds.attrs
    out: dict[str, Any] = {
        "status": str(a.get("status", "failed")),
        "status_reason": str(a.get("status_reason", "")),
        "n_particles": _float(a.get("n_particles")),
        "mean_spacing": _float(a.get("dx")),
        "n_steps": _float(a.get("n_steps")),
        "median_step_seconds": _float(a.get("median_step_seconds")),
        "wall_seconds": _float(a.get("wall_seconds")),
    }
    out["t_reached"] = float(ds["time"].values[-1]) if "time" in ds.dims and ds.sizes[
        "time"] else math.nan

    def _series(name: str) -> np.ndarray:
        if name not in ds or ds[name].size < 2:
            return np.zeros(0)
        return np.asarray(ds[name].values[1:], dtype=float)  # the t = 0 record has no step

    it = _series("solver_iterations")
    out["solver_iterations_median"] = float(np.median(it)) if it.size else math.nan
    out["solver_iterations_max"] = float(np.max(it)) if it.size else math.nan
    for name in ("divergence_after", "density_error"):
        s = _series(name)
        s = s[np.isfinite(s)]
        out[f"{name}_max"] = float(np.max(s)) if s.size else math.nan
        out[f"{name}_median"] = float(np.median(s)) if s.size else math.nan
    return out


#: study dataset variables: name -> (units, long_name)
STUDY_VARS: dict[str, tuple[str, str]] = {
    "error": ("1", "error of the case: mean relative L2 error of the reference variables, "
                   "or the scene's exact-solution error"),
    "median_step_seconds": ("s", "median wall time per step"),
    "wall_seconds": ("s", "total wall time of the run"),
    "solver_iterations_median": ("1", "median iterations of the pressure solve"),
    "solver_iterations_max": ("1", "maximum iterations of the pressure solve"),
    "divergence_after_max": ("s-1", "max over time of the RMS divergence after projection"),
    "divergence_after_median": ("s-1", "median over time of the RMS divergence after "
                                       "projection"),
    "density_error_max": ("1", "max over time of the density error"),
    "density_error_median": ("1", "median over time of the density error"),
    "n_particles": ("1", "number of particles"),
    "mean_spacing": ("m", "mean particle spacing dx"),
    "n_steps": ("1", "steps taken"),
    "t_reached": ("s", "simulated time reached"),
}
STRING_VARS: dict[str, str] = {
    "status": "ok, diverged, failed, or excluded (not a case of the study)",
    "status_reason": "why the case diverged or failed",
    "case_id": "case identifier (DIR/cases/<case_id>.nc)",
    "reference_file": "reference run the error is measured against (relative to DIR)",
}


def assemble(study: Study, outdir: Path, ref_by_case: dict[str, ReferencePlan],
             modes: dict[str, str] | None = None) -> xr.Dataset:
    """Gather the case datasets of a study into the study dataset. ``modes``: how each
    problem's error is defined (exact, reference or none; see :func:`error_mode`)."""
    from .reference import error_metric

    axes = study.axes
    dims = ["problem"] + [a.name for a in axes]
    shape = tuple([len(study.problems)] + [len(a.values) for a in axes])
    num: dict[str, np.ndarray] = {k: np.full(shape, np.nan) for k in STUDY_VARS}
    strs: dict[str, np.ndarray] = {k: np.full(shape, "", dtype=object) for k in STRING_VARS}
    strs["status"][...] = "excluded"
    err_vars: dict[str, tuple[str, str]] = {}
    extra: dict[str, np.ndarray] = {}
    refs: dict[Path, xr.Dataset | None] = {}
    modes = dict(modes or {})
    for p in study.problems:
        m = modes.get(p.name) or error_mode(study, p.name)
        modes[p.name] = "reference" if m == "auto" else m
    ref_vars = {p.name: reference_variables(p.scene) for p in study.problems}

    def _ref(plan: ReferencePlan) -> xr.Dataset | None:
        if plan.path not in refs:
            try:
                refs[plan.path] = xr.load_dataset(plan.path)
            except Exception:
                refs[plan.path] = None
        return refs[plan.path]

    def _put(name: str, idx: tuple, value: float, units: str, long_name: str) -> None:
        if name not in extra:
            extra[name] = np.full(shape, np.nan)
            err_vars[name] = (units, long_name)
        extra[name][idx] = value

    for c in study.cases:
        idx = c.index
        path = outdir / "cases" / f"{c.case_id}.nc"
        strs["case_id"][idx] = c.case_id
        try:
            ds = xr.load_dataset(path)
        except Exception as exc:
            strs["status"][idx] = "failed"
            strs["status_reason"][idx] = f"no readable run dataset ({type(exc).__name__})"
            continue
        s = case_summary(ds)
        strs["status"][idx] = s["status"]
        strs["status_reason"][idx] = s["status_reason"]
        for k in STUDY_VARS:
            if k in s:
                num[k][idx] = s[k]
        mode = modes[c.problem]
        err = math.nan
        if mode == "exact":
            err, metrics = exact_error(ds.attrs, error_metric(study, c.problem))
            for m, v in metrics.items():
                _put(f"metric_{m}", idx, v, "1", f"exact-solution metric {m} of the scene")
        else:
            _, metrics = exact_error(ds.attrs)
            for m, v in metrics.items():
                _put(f"metric_{m}", idx, v, "1", f"metric {m} reported by the scene")
        if mode == "reference":
            plan = ref_by_case.get(c.case_id)
            ref = _ref(plan) if plan is not None else None
            if plan is not None:
                strs["reference_file"][idx] = str(plan.path.relative_to(outdir))
            if ref is not None and ref.attrs.get("status") == "ok":
                errs = case_errors(ds, ref, ref_vars[c.problem])
                for v, e in errs.items():
                    _put(f"error_{v}", idx, e if s["status"] == "ok" else math.nan, "1",
                         f"relative L2 error of {v} against the reference")
                finite = [e for e in errs.values() if math.isfinite(e)]
                if finite and len(finite) == len(errs):
                    err = float(np.mean(finite))
        if s["status"] != "ok":
            err = math.nan  # a run that stopped early has no comparable time series
        num["error"][idx] = err

    coords: dict[str, Any] = {"problem": xr.Variable("problem", [p.name for p in
                                                                  study.problems],
                                                     {"long_name": "problem"})}
    for a in axes:
        attrs = {"long_name": a.long_name, "config_key": a.key,
                 "physical": int(a.physical), "labels": ", ".join(a.labels)}
        if not a.numeric:
            attrs["values"] = yaml.safe_dump(a.values, default_flow_style=True).strip()
        coords[a.name] = xr.Variable(a.name, a.coord(), attrs)
    data_vars: dict[str, Any] = {}
    for k, (units, long_name) in STUDY_VARS.items():
        data_vars[k] = xr.Variable(dims, num[k], {"units": units, "long_name": long_name})
    for k, (units, long_name) in err_vars.items():
        data_vars[k] = xr.Variable(dims, extra[k], {"units": units, "long_name": long_name})
    for k, long_name in STRING_VARS.items():
        data_vars[k] = xr.Variable(dims, strs[k].astype(str).astype(object),
                                   {"long_name": long_name})
    ref_ax = study.refinement_axis
    if ref_ax is not None:
        k_ax = dims.index(ref_ax.name)
        other_shape = shape[:k_ax] + shape[k_ax + 1:]
        order = np.full(other_shape, np.nan)
        for j in np.ndindex(*other_shape):
            sl = j[:k_ax] + (slice(None),) + j[k_ax:]
            order[j] = observed_order(num["mean_spacing"][sl], num["error"][sl])
        data_vars["order"] = xr.Variable(
            dims[:k_ax] + dims[k_ax + 1:], order,
            {"units": "1", "long_name": f"observed order of convergence p (error ~ dx^p, "
                                        f"fitted over axis {ref_ax.name})"})

    from .output import versions

    attrs: dict[str, Any] = {
        "Conventions": "CF-1.8",
        "title": f"sphlab study: {study.name}" + (" (quick)" if study.quick else ""),
        "sphlab_kind": "study",
        "study_name": study.name,
        "description": study.description,
        "study_file": study.path,
        "quick": int(study.quick),
        "study": yaml.safe_dump(study.spec, sort_keys=False),
        "axes": ",".join(a.name for a in axes),
        "axis_keys": ",".join(a.key for a in axes),
        "refinement_axis": ref_ax.name if ref_ax is not None else "",
        "stability_axes": ";".join(",".join(pair) for pair in _stability_pairs(study)),
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "n_cases": len(study.cases),
        **versions(),
    }
    for p in study.problems:
        attrs[f"problem_{p.name}_source"] = p.source
        attrs[f"problem_{p.name}_scene"] = p.scene
        attrs[f"problem_{p.name}_error"] = modes[p.name]
        attrs[f"problem_{p.name}_reference_variables"] = ",".join(ref_vars[p.name])
        plans = {pl.path: pl for cid, pl in ref_by_case.items()
                 if pl.problem == p.name and modes[p.name] == "reference"}
        if plans:
            info = []
            for path, pl in plans.items():
                r = _ref(pl)
                st = r.attrs.get("status", "missing") if r is not None else "missing"
                n = r.attrs.get("n_particles", pl.cfg.particles.n) if r is not None else (
                    pl.cfg.particles.n)
                info.append((str(path.relative_to(outdir)), pl.config_hash, int(n),
                             pl.cfg.time.dt, pl.cfg.time.t_end, str(st)))
            attrs[f"reference_{p.name}_files"] = ",".join(i[0] for i in info)
            attrs[f"reference_{p.name}_hashes"] = ",".join(i[1] for i in info)
            attrs[f"reference_{p.name}_n_particles"] = ",".join(str(i[2]) for i in info)
            attrs[f"reference_{p.name}_dt"] = ",".join(f"{i[3]:g}" for i in info)
            attrs[f"reference_{p.name}_t_end"] = ",".join(f"{i[4]:g}" for i in info)
            attrs[f"reference_{p.name}_status"] = ",".join(i[5] for i in info)
            attrs[f"reference_{p.name}_config"] = "\n---\n".join(
                C.to_yaml(pl.cfg) for pl in plans.values())
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


# --------------------------------------------------------------------------- table
def _fmt(v: float, spec: str) -> str:
    return "-" if not math.isfinite(v) else format(v, spec)


def _iter_cases(ds: xr.Dataset):
    """(problem, {axis: label}, index) for every case of a study dataset."""
    axes = [a for a in ds.attrs.get("axes", "").split(",") if a]
    dims = ["problem"] + axes
    status = ds["status"].transpose(*dims).values
    for idx in np.ndindex(*status.shape):
        if status[idx] == "excluded":
            continue
        labels = {a: _coord_label(ds, a, idx[1 + k]) for k, a in enumerate(axes)}
        yield str(ds["problem"].values[idx[0]]), labels, idx


def _coord_label(ds: xr.Dataset, axis: str, k: int) -> str:
    v = ds[axis].values[k]
    if isinstance(v, (float, np.floating)):
        return f"{float(v):g}"
    return str(v)


def format_table(ds: xr.Dataset, reason_width: int = 48) -> str:
    """One row per case: problem, axis values, status, error, cost, solver iterations."""
    axes = [a for a in ds.attrs.get("axes", "").split(",") if a]
    dims = ["problem"] + axes
    V = {k: ds[k].transpose(*dims).values for k in (
        "status", "status_reason", "error", "median_step_seconds", "wall_seconds",
        "solver_iterations_median", "solver_iterations_max", "n_particles")}
    head = ["problem", *axes, "N", "status", "error", "ms/step", "total s", "iters",
            "reason"]
    rows = []
    for prob, labels, idx in _iter_cases(ds):
        reason = str(V["status_reason"][idx])
        if len(reason) > reason_width:
            reason = reason[: reason_width - 3] + "..."
        it_med, it_max = V["solver_iterations_median"][idx], V["solver_iterations_max"][idx]
        its = f"{_fmt(it_med, '.0f')}/{_fmt(it_max, '.0f')}"
        rows.append([prob, *labels.values(), _fmt(V["n_particles"][idx], ".0f"),
                     str(V["status"][idx]), _fmt(V["error"][idx], ".3e"),
                     _fmt(V["median_step_seconds"][idx] * 1e3, ".1f"),
                     _fmt(V["wall_seconds"][idx], ".1f"), its, reason])
    widths = [max(len(str(r[k])) for r in [head, *rows]) for k in range(len(head))]
    numeric_cols = {"N", "error", "ms/step", "total s", "iters"}

    def line(r):
        cells = []
        for k, c in enumerate(r):
            w = widths[k]
            cells.append(str(c).rjust(w) if head[k] in numeric_cols else str(c).ljust(w))
        return "  ".join(cells).rstrip()

    out = [line(head), line(["-" * w for w in widths])] + [line(r) for r in rows]
    if "order" in ds:
        ref_ax = ds.attrs.get("refinement_axis", "")
        others = [d for d in ds["order"].dims]
        o = ds["order"].transpose(*others).values
        lines = []
        for idx in np.ndindex(*o.shape):
            if math.isfinite(o[idx]):
                lab = ", ".join(f"{d}={_coord_label(ds, d, idx[k])}" if d != "problem"
                                else str(ds["problem"].values[idx[k]])
                                for k, d in enumerate(others))
                lines.append(f"  {lab}: p = {o[idx]:.2f}")
        if lines:
            out.append("")
            out.append(f"observed order of convergence over {ref_ax} (error ~ dx^p, "
                       "dx ~ N^-1/2):")
            out += lines
    return "\n".join(out)


# --------------------------------------------------------------------------- figures
def _stability_pairs(study: Study) -> list[tuple[str, str]]:
    """Axis pairs of the stability maps: ``plots: {stability: [[a, b], ...]}`` or every
    pair of numeric axes (at most three), else the first two axes."""
    names = [a.name for a in study.axes]
    given = study.plots.get("stability")
    if given:
        pairs = []
        for pair in given:
            if (not isinstance(pair, list) or len(pair) != 2
                    or any(x not in names for x in pair)):
                raise C.ConfigError(f"plots.stability: {pair!r}: give pairs of axis names "
                                    f"from {', '.join(names)}")
            pairs.append((str(pair[0]), str(pair[1])))
        return pairs
    numeric = [a.name for a in study.axes if a.numeric and len(a.values) > 1]
    pairs = list(itertools.combinations(numeric, 2))[:3]
    if not pairs:
        multi = [a.name for a in study.axes if len(a.values) > 1]
        if len(multi) >= 2:
            pairs = [(multi[0], multi[1])]
    return pairs


def _log_if_wide(setter: Callable, values: np.ndarray, ratio: float = 5.0) -> None:
    """Log scale when the positive values span more than ``ratio``."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size and np.all(v > 0) and v.max() / v.min() > ratio:
        setter("log")


def _sparse_minor_labels(ax) -> None:
    """No minor tick labels on a log axis that already has major ones (they collide)."""
    from matplotlib.ticker import NullFormatter

    for axis, scale in ((ax.xaxis, ax.get_xscale()), (ax.yaxis, ax.get_yscale())):
        lo, hi = sorted(axis.get_view_interval())
        if scale == "log" and lo > 0 and math.floor(math.log10(hi)) > math.floor(
                math.log10(lo)):
            axis.set_minor_formatter(NullFormatter())


def _case_label(labels: dict[str, str], varying: list[str]) -> str:
    return ", ".join(labels[a] for a in varying) or "case"


def study_figures(ds: xr.Dataset, outdir: str | Path) -> list[Path]:
    """Draw the study figures from a study dataset; returns the written paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    axes = [a for a in ds.attrs.get("axes", "").split(",") if a]
    dims = ["problem"] + axes
    varying = [a for a in axes if ds.sizes[a] > 1]
    V = {k: ds[k].transpose(*dims).values for k in (
        "status", "error", "median_step_seconds", "wall_seconds", "n_particles",
        "mean_spacing")}
    written: list[Path] = []
    problems = [str(p) for p in ds["problem"].values]
    for ip, prob in enumerate(problems):
        cases = [(lab, idx) for pr, lab, idx in _iter_cases(ds) if pr == prob]
        # ---- Pareto front of error against cost
        pts = [(lab, idx) for lab, idx in cases if V["status"][idx] == "ok"
               and math.isfinite(V["error"][idx]) and V["error"][idx] > 0]
        if pts:
            # colour by the first varying axis other than the refinement one, text labels
            # from the remaining varying axes: every case is named, the labels stay short
            ref_name = ds.attrs.get("refinement_axis", "")
            colour_axis = next((a for a in varying if a != ref_name), None)
            text_axes = [a for a in varying if a != colour_axis]
            groups = (list(dict.fromkeys(lab[colour_axis] for lab, _ in pts))
                      if colour_axis else [None])
            cmap = plt.get_cmap("tab10" if len(groups) <= 10 else "tab20")
            fig, axs = plt.subplots(1, 2, figsize=(13, 5.2), constrained_layout=True)
            for ax, (cost_name, scale, xlabel) in zip(axs, (
                    ("median_step_seconds", 1e3, "median wall time per step (ms)"),
                    ("wall_seconds", 1.0, "total wall time (s)")), strict=True):
                cost = np.array([V[cost_name][idx] * scale for _, idx in pts])
                err = np.array([V["error"][idx] for _, idx in pts])
                ok = np.isfinite(cost)
                order = np.argsort(cost[ok], kind="stable")
                front, best = [], math.inf
                for k in np.flatnonzero(ok)[order]:
                    if err[k] < best:
                        front.append(k)
                        best = err[k]
                if front:
                    ax.plot(cost[front], err[front], "-", color="tab:red", lw=1.2, zorder=2)
                    ax.scatter(cost[front], err[front], s=110, facecolors="none",
                               edgecolors="tab:red", lw=1.5, zorder=4, label="Pareto front")
                for g, group in enumerate(groups):
                    sel = [k for k, (lab, _) in enumerate(pts)
                           if ok[k] and (group is None or lab[colour_axis] == group)]
                    ax.scatter(cost[sel], err[sel], s=30, color=cmap(g % cmap.N), zorder=3,
                               label=(f"{colour_axis} = {group}" if group is not None
                                      else "case"))
                offsets = ((4, 3), (4, -10), (-4, 9), (4, 14))
                for k, (lab, _) in enumerate(pts):
                    if ok[k]:
                        text = (_case_label(lab, text_axes) if text_axes
                                else _case_label(lab, varying))
                        dx_, dy_ = offsets[k % len(offsets)]
                        ax.annotate(text, (cost[k], err[k]), textcoords="offset points",
                                    xytext=(dx_, dy_), ha="left" if dx_ > 0 else "right",
                                    fontsize=7)
                _log_if_wide(ax.set_xscale, cost[ok])
                _log_if_wide(ax.set_yscale, err[ok])
                _sparse_minor_labels(ax)
                ax.set_xlabel(xlabel)
                ax.set_ylabel("error (relative L2)")
                ax.grid(True, which="both", alpha=0.3)
            axs[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                          title=(f"labels: {', '.join(text_axes)}" if text_axes and
                                 colour_axis else None), title_fontsize=8)
            fig.suptitle(f"{ds.attrs.get('study_name', '')}: {prob}, error against cost")
            p = outdir / f"pareto_{prob}.png"
            fig.savefig(p, dpi=120)
            plt.close(fig)
            written.append(p)
        # ---- convergence
        ref_ax = ds.attrs.get("refinement_axis", "")
        if ref_ax and ref_ax in axes and ds.sizes[ref_ax] > 1:
            k_ax = axes.index(ref_ax)
            others = [a for a in axes if a != ref_ax]
            other_shape = tuple(ds.sizes[a] for a in others)
            fig, ax = plt.subplots(figsize=(6.5, 5), constrained_layout=True)
            drawn = 0
            for j in np.ndindex(*other_shape):
                sl = (ip,) + j[:k_ax] + (slice(None),) + j[k_ax:]
                n = V["n_particles"][sl]
                e = V["error"][sl]
                ok = np.isfinite(n) & np.isfinite(e) & (e > 0)
                if ok.sum() < 1:
                    continue
                label = ", ".join(_coord_label(ds, a, j[m]) for m, a in enumerate(others)
                                  if ds.sizes[a] > 1) or prob
                if "order" in ds:
                    o = float(ds["order"].transpose("problem", *others).values[(ip,) + j])
                    if math.isfinite(o):
                        label += f" (p = {o:.2f})"
                ax.loglog(n[ok], e[ok], "-o", label=label)
                drawn += 1
            if drawn:
                ax.set_xlabel("particles N (mean spacing dx ~ N^-1/2)")
                ax.set_ylabel("error (relative L2)")
                ax.set_title(f"{prob}: convergence (error ~ dx^p)")
                ax.grid(True, which="both", alpha=0.3)
                ax.legend(fontsize=8)
                p = outdir / f"convergence_{prob}.png"
                fig.savefig(p, dpi=120)
                written.append(p)
            plt.close(fig)
        # ---- stability maps
        pairs = [tuple(s.split(",")) for s in ds.attrs.get("stability_axes", "").split(";")
                 if s]
        for a_x, a_y in pairs:
            if a_x not in axes or a_y not in axes:
                continue
            written.append(_stability_map(ds, plt, ip, prob, a_x, a_y, axes, V["status"],
                                          outdir))
    return written


def _stability_map(ds, plt, ip: int, prob: str, a_x: str, a_y: str, axes: list[str],
                   status: np.ndarray, outdir: Path) -> Path:
    """Stable / diverged / failed at each pair of values of two axes (the other axes
    pooled: a mixed outcome is marked as such, and k/n counts the stable cases)."""
    from matplotlib.ticker import NullFormatter

    kx, ky = axes.index(a_x), axes.index(a_y)

    def positions(a: str):
        v = ds[a].values
        if np.issubdtype(v.dtype, np.number):
            return v.astype(float), None
        return np.arange(len(v), dtype=float), [str(x) for x in v]

    xs, xlab = positions(a_x)
    ys, ylab = positions(a_y)
    sub = status[ip]
    fig, ax = plt.subplots(figsize=(7, 5), constrained_layout=True)
    style = {"ok": ("o", "tab:green", "stable"),
             "mixed": ("^", "tab:orange", "stable in some cases"),
             "diverged": ("X", "tab:red", "diverged"),
             "failed": ("s", "black", "failed")}
    seen = set()
    for i in range(len(xs)):
        for j in range(len(ys)):
            sl = [slice(None)] * sub.ndim
            sl[kx], sl[ky] = i, j
            vals = [s for s in np.ravel(sub[tuple(sl)]) if s != "excluded"]
            if not vals:
                continue
            n_ok = vals.count("ok")
            kind = ("ok" if n_ok == len(vals) else "mixed" if n_ok else
                    "diverged" if "diverged" in vals else "failed")
            m, col, lab = style[kind]
            ax.scatter([xs[i]], [ys[j]], marker=m, s=120, color=col,
                       label=None if kind in seen else lab, zorder=3)
            seen.add(kind)
            if len(vals) > 1:
                ax.annotate(f"{n_ok}/{len(vals)}", (xs[i], ys[j]),
                            textcoords="offset points", xytext=(8, 6), fontsize=7)
    for a, vals, lab, setter, ticks, axis in (
            (a_x, xs, xlab, ax.set_xscale, ax.set_xticks, ax.xaxis),
            (a_y, ys, ylab, ax.set_yscale, ax.set_yticks, ax.yaxis)):
        if lab is not None:
            ticks(vals, lab, rotation=30 if a == a_x else 0, fontsize=8)
        else:
            _log_if_wide(setter, vals)
            ticks(vals, [f"{v:g}" for v in vals], fontsize=8)
            axis.set_minor_formatter(NullFormatter())
    ax.set_xlabel(f"{a_x} ({ds[a_x].attrs.get('config_key', '')})")
    ax.set_ylabel(f"{a_y} ({ds[a_y].attrs.get('config_key', '')})")
    ax.set_title(f"{prob}: stability")
    ax.margins(0.15)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    p = outdir / f"stability_{prob}_{a_x}_{a_y}.png"
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p


# --------------------------------------------------------------------------- driver
def _connect(address: str) -> Any:
    try:
        from distributed import Client
    except ImportError:
        raise C.ConfigError("--scheduler needs dask.distributed: pip install "
                            "'sphlab[dask]'") from None
    try:
        return Client(address, timeout="15s", set_as_default=False)
    except Exception as exc:
        raise C.ConfigError(f"--scheduler {address!r}: cannot connect: {exc}") from None


def _clean_stale(folder: Path) -> None:
    """Remove temporary files a killed study left behind."""
    if folder.is_dir():
        for p in folder.glob(".*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _reference_job(study: Study, plan: ReferencePlan, limit: float | None) -> dict:
    return {"case_id": plan.case_id, "kind": "reference", "raw": plan.raw,
            "overrides": plan.overrides, "quick": study.quick, "path": str(plan.path),
            "time_limit": limit,
            "attrs": {"case_hash": plan.config_hash, "case_id": plan.case_id,
                      "study_name": study.name, "reference_of": plan.problem}}


def _needs_reference(study: Study, outdir: Path, problem: str) -> bool:
    """For an ``auto`` problem: whether some finished case lacks the exact-solution
    metric (then the problem is measured against a reference run instead)."""
    from .reference import error_metric

    attr = f"metric_{error_metric(study, problem)}"
    for c in study.cases:
        if c.problem != problem:
            continue
        try:
            with xr.open_dataset(outdir / "cases" / f"{c.case_id}.nc") as d:
                if d.attrs.get("status") == "ok" and attr not in d.attrs:
                    return True
        except Exception:
            continue
    return False


def run_study(study: Study, outdir: Path, workers: int | None = None,
              client: Any = None, vtk: bool = False) -> xr.Dataset:
    """Run (or resume) a validated study into ``outdir``; returns the study dataset.

    References of problems measured against a reference run go first, with the cases;
    a problem whose scene reports exact-solution metrics (``auto``) gets its reference
    only when its cases turn out not to carry the metric.
    """
    from .output import write_atomic

    plans, ref_by_case = plan_references(study, outdir)
    _stability_pairs(study)  # validates plots.stability
    modes = {p.name: error_mode(study, p.name) for p in study.problems}
    limits = study.limits
    case_limit = limits.get("case_seconds")
    ref_limit = limits.get("reference_seconds")
    (outdir / "cases").mkdir(parents=True, exist_ok=True)
    _clean_stale(outdir / "cases")
    if plans:
        (outdir / "reference").mkdir(parents=True, exist_ok=True)
        _clean_stale(outdir / "reference")
    (outdir / "study.yaml").write_text(yaml.safe_dump(study.spec, sort_keys=False))

    jobs: list[dict] = []
    n_done_refs = n_done_cases = 0
    for plan in plans.values():
        if modes[plan.problem] != "reference":
            continue
        if is_finished(plan.path, plan.config_hash, ref_limit):
            n_done_refs += 1
            continue
        jobs.append(_reference_job(study, plan, ref_limit))
    for c in study.cases:
        path = outdir / "cases" / f"{c.case_id}.nc"
        if is_finished(path, c.config_hash, case_limit):
            n_done_cases += 1
            continue
        jobs.append({"case_id": c.case_id, "kind": "case",
                     "raw": next(p.raw for p in study.problems if p.name == c.problem),
                     "overrides": c.overrides, "quick": study.quick, "path": str(path),
                     "time_limit": case_limit,
                     "attrs": {"case_hash": c.config_hash, "case_id": c.case_id,
                               "study_name": study.name, "problem": c.problem,
                               **{f"axis_{k}": v for k, v in c.labels.items()}}})
    n_refs = sum(1 for pl in plans.values() if modes[pl.problem] == "reference")
    where = (f"Dask scheduler {client.scheduler.address}" if client is not None
             else f"{min(workers or 1, max(len(jobs), 1))} worker process(es)")
    _log(f"sphlab bench: study {study.name}{' (quick)' if study.quick else ''}: "
         f"{len(study.cases)} cases ({n_done_cases} already finished), {n_refs} "
         f"reference run(s) ({n_done_refs} cached); running {len(jobs)} on {where}")
    counter = {"done": 0, "todo": len(jobs)}
    t_start = time.perf_counter()

    def _record(spec: dict, failure: str | None, ds: xr.Dataset | None = None) -> None:
        counter["done"] += 1
        path = Path(spec["path"])
        if ds is not None:
            write_atomic(ds, path)
        elif failure is not None:
            cfg = C.resolve(spec["raw"], spec["overrides"], quick=spec["quick"])
            stub = _stub_dataset(cfg, failure, 0.0)
            stub.attrs.update(spec["attrs"])
            stub.attrs["case_seconds_limit"] = float(spec.get("time_limit") or 0.0)
            write_atomic(stub, path)
        try:
            with xr.open_dataset(path) as d:
                st, why = d.attrs.get("status", "?"), d.attrs.get("status_reason", "")
                wall = _float(d.attrs.get("case_wall_seconds", d.attrs.get("wall_seconds")))
        except Exception:
            st, why, wall = "failed", failure or "unreadable", math.nan
        kind = "reference " if spec["kind"] == "reference" else ""
        _log(f"[{counter['done']}/{counter['todo']}] {kind}{spec['case_id']}: {st}"
             + (f" ({why})" if why else "") + f", {_fmt(wall, '.1f')} s")

    def _run(batch: list[dict]) -> None:
        if not batch:
            return
        if client is not None:
            run_dask(batch, client, _record)
        else:
            run_local(batch, max(1, workers or 1), lambda s, f: _record(s, f))

    _run(jobs)
    # second phase: the references that exact-solution problems turned out to need
    late: list[dict] = []
    for name, mode in modes.items():
        if mode != "auto":
            continue
        if _needs_reference(study, outdir, name):
            modes[name] = "reference"
            for plan in {pl.config_hash: pl for pl in plans.values()
                         if pl.problem == name}.values():
                if not is_finished(plan.path, plan.config_hash, ref_limit):
                    late.append(_reference_job(study, plan, ref_limit))
        else:
            modes[name] = "exact"
    if late:
        counter["todo"] += len(late)
        _log(f"sphlab bench: {len(late)} reference run(s) for problems without an "
             "exact-solution error metric")
        _run(late)
    if counter["todo"]:
        _log(f"sphlab bench: ran {counter['todo']} job(s) in "
             f"{time.perf_counter() - t_start:.1f} s")
    ds = assemble(study, outdir, ref_by_case, modes)
    write_atomic(ds, outdir / "study.nc")
    if vtk:
        from .vtk import write_vtk

        for c in study.cases:
            nc = outdir / "cases" / f"{c.case_id}.nc"
            pvd = outdir / "vtk" / f"{c.case_id}.pvd"
            if pvd.is_file() and pvd.stat().st_mtime >= nc.stat().st_mtime:
                continue
            with xr.open_dataset(nc) as run_ds:
                if "snapshot_time" in run_ds and run_ds.sizes.get("snapshot", 0):
                    write_vtk(run_ds, outdir / "vtk", c.case_id)
    return ds


def main(args: argparse.Namespace) -> int:
    """``sphlab bench`` (see INTERFACE.md): 0 every case ran, 2 bad input, 130 Ctrl-C."""
    def bad(msg: str) -> int:
        print(f"sphlab: error: {msg}", file=sys.stderr)
        return EXIT_BAD_INPUT

    try:
        study = load_study(args.study, quick=bool(getattr(args, "quick", False)))
    except C.ConfigError as exc:
        return bad(str(exc))
    workers = getattr(args, "workers", None)
    if workers is None:
        workers = os.cpu_count() or 1
    if workers < 1:
        return bad(f"--workers {workers}: must be >= 1")
    vtk = bool(getattr(args, "vtk", False))
    if vtk:
        try:
            from .vtk import require_meshio

            require_meshio()
        except ImportError as exc:
            return bad(str(exc))
    out = getattr(args, "output", None)
    outdir = Path(out) if out else Path("out") / (study.name + ("_quick" if study.quick
                                                                 else ""))
    if outdir.exists() and not outdir.is_dir():
        return bad(f"-o {str(outdir)!r}: exists and is not a directory")
    try:
        plan_references(study, outdir)  # validates the reference configurations
        _stability_pairs(study)
    except C.ConfigError as exc:
        return bad(str(exc))
    client = None
    if getattr(args, "scheduler", None):
        try:
            client = _connect(args.scheduler)
        except C.ConfigError as exc:
            return bad(str(exc))
    def _terminate(signum, frame):
        raise KeyboardInterrupt

    old_term = None
    if threading.current_thread() is threading.main_thread():
        old_term = signal.signal(signal.SIGTERM, _terminate)  # stop the workers too
    try:
        ds = run_study(study, outdir, workers=workers, client=client, vtk=vtk)
    except KeyboardInterrupt:
        _log("sphlab bench: interrupted; finished cases are kept, rerun the same command "
             "to resume")
        return EXIT_INTERRUPTED
    finally:
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
        if client is not None:
            client.close()
    table = format_table(ds)
    (outdir / "table.txt").write_text(table + "\n")
    for p in study_figures(ds, outdir):
        _log(f"wrote {p}")
    _log(f"wrote {outdir / 'study.nc'}")
    print(table)
    return EXIT_OK
