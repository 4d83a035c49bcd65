"""Accuracy of a study's cases: exact solutions, high-resolution references, errors, orders.

Where a scene has an exact solution it reports error metrics itself
(:meth:`sphlab.interfaces.Scene.metrics`, stored as run-dataset attributes ``metric_<name>``).
Otherwise the reference is a high-resolution run of the same problem, computed once per
problem (and per value of the physical axes: viscosity, density ratio, ...), cached under
``DIR/reference/`` by a hash of its resolved configuration. The error of a case is the
relative L2 error of each of the scene's ``reference_variables`` time series against the
reference, both interpolated onto common times, averaged into ``error``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from . import config as C
from . import registry
from .interfaces import Scene
from .study import Case, Study, config_hash

__all__ = ["ReferencePlan", "plan_references", "error_mode", "error_metric", "series_error",
           "case_errors", "exact_error", "observed_order"]

#: points of the common time grid on which the time series are compared
N_COMMON_TIMES = 201


@dataclass
class ReferencePlan:
    """One reference run: the problem, its overrides, the resolved config and its hash."""

    problem: str
    overrides: dict[str, Any]
    cfg: Any
    config_hash: str
    path: Path
    raw: dict
    cases: list[str] = field(default_factory=list)

    @property
    def case_id(self) -> str:
        return f"{self.problem}-{self.config_hash}"


def scene_has_exact_solution(scene_name: str) -> bool:
    """Whether the scene class overrides :meth:`Scene.metrics` (an exact solution)."""
    cls = registry.get_plugin_class("scenes", scene_name)
    return getattr(cls, "metrics", None) is not Scene.metrics


def reference_variables(scene_name: str) -> tuple[str, ...]:
    cls = registry.get_plugin_class("scenes", scene_name)
    return tuple(getattr(cls, "reference_variables", ()) or ())


def error_mode(study: Study, problem: str) -> str:
    """How the error of a problem's cases is defined, before anything ran:

    ``none`` (``reference: {use: none}``), ``exact`` (``use: exact``, or a ``metric:``
    named), ``reference`` (``use: run``, or ``auto`` for a scene without exact-solution
    metrics) or ``auto`` (a scene that reports metrics: exact when its cases carry
    ``metric_error``, else a reference run, decided once the cases have run).
    """
    p = next(q for q in study.problems if q.name == problem)
    use = p.reference.get("use", "auto")
    if use == "none":
        return "none"
    if use == "exact" or (use == "auto" and p.reference.get("metric")):
        return "exact"
    if use == "run":
        return "reference"
    return "auto" if scene_has_exact_solution(p.scene) else "reference"


def error_metric(study: Study, problem: str) -> str:
    """The scene metric used as the exact-solution error (default ``error``)."""
    p = next(q for q in study.problems if q.name == problem)
    return str(p.reference.get("metric") or "error")


def plan_references(study: Study, outdir: Path) -> tuple[dict[str, ReferencePlan],
                                                           dict[str, ReferencePlan]]:
    """The reference runs the study needs.

    Returns (plans by hash, plan by case id). The cases of one problem that share the
    values of every physical axis share one reference: by default ``scale`` (4) times the
    largest particle count among them, time step the smallest dt divided by sqrt(scale)
    (space and time refined together), end time the largest t_end; any dotted key given
    under ``reference:`` wins. Raises ConfigError when a reference config is invalid.
    """
    plans: dict[str, ReferencePlan] = {}
    by_case: dict[str, ReferencePlan] = {}
    phys = [k for k, a in enumerate(study.axes) if a.physical]
    for p in study.problems:
        if error_mode(study, p.name) not in ("reference", "auto"):
            continue
        groups: dict[tuple, list[Case]] = {}
        for c in study.cases:
            if c.problem == p.name:
                groups.setdefault(tuple(c.index[1 + k] for k in phys), []).append(c)
        ref = p.reference
        scale = float(ref.get("scale", 4))
        explicit = {k: v for k, v in ref.items() if k not in ("use", "scale", "metric")}
        for key, cases in groups.items():
            base = dict(cases[0].overrides)
            for a in study.axes:  # drop numerical axes, keep physical ones
                if not a.physical:
                    base.pop(a.key, None)
            for k in phys:
                a = study.axes[k]
                base[a.key] = a.values[key[phys.index(k)]]
            n_max = max(c.cfg.particles.n for c in cases)
            dt_min = min(c.cfg.time.dt for c in cases)
            t_end = max(c.cfg.time.t_end for c in cases)
            over = {**base, "particles.n": int(round(scale * n_max)),
                    "time.dt": float(f"{dt_min / math.sqrt(scale):.6g}"),
                    "time.t_end": t_end, **explicit}
            try:
                cfg = C.resolve(p.raw, over, quick=study.quick)
            except C.ConfigError as exc:
                raise C.ConfigError(f"reference of problem {p.name}: {exc}") from None
            h = config_hash(cfg)
            plan = plans.get(h)
            if plan is None:
                plan = plans[h] = ReferencePlan(
                    problem=p.name, overrides=over, cfg=cfg, config_hash=h, raw=p.raw,
                    path=outdir / "reference" / f"{p.name}-{h}.nc")
            for c in cases:
                plan.cases.append(c.case_id)
                by_case[c.case_id] = plan
    return plans, by_case


# --------------------------------------------------------------------------- errors
def series_error(t_case: np.ndarray, a: np.ndarray, t_ref: np.ndarray, r: np.ndarray,
                 n_points: int = N_COMMON_TIMES) -> float:
    """Relative L2 error ||a - r|| / ||r|| of a time series against the reference, both
    linearly interpolated onto ``n_points`` common times spanning the overlap of the two
    runs. NaN when they do not overlap or either has non-finite values."""
    t_case, a = np.asarray(t_case, float), np.asarray(a, float)
    t_ref, r = np.asarray(t_ref, float), np.asarray(r, float)
    if t_case.size < 2 or t_ref.size < 2:
        return math.nan
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(r))):
        return math.nan
    t0 = max(t_case[0], t_ref[0])
    t1 = min(t_case[-1], t_ref[-1])
    if not t1 > t0:
        return math.nan
    grid = np.linspace(t0, t1, n_points)
    ai = np.interp(grid, t_case, a)
    ri = np.interp(grid, t_ref, r)
    norm_r = float(np.linalg.norm(ri))
    diff = float(np.linalg.norm(ai - ri))
    if norm_r == 0.0:
        return diff / math.sqrt(n_points)
    return diff / norm_r


def case_errors(case: xr.Dataset, ref: xr.Dataset, variables: tuple[str, ...]
                ) -> dict[str, float]:
    """Relative L2 error of each reference variable present in both datasets."""
    out: dict[str, float] = {}
    for v in variables:
        if v in case and v in ref and "time" in case[v].dims and "time" in ref[v].dims:
            out[v] = series_error(case["time"].values, case[v].values, ref["time"].values,
                                  ref[v].values)
    return out


def exact_error(attrs: dict, metric: str = "error") -> tuple[float, dict[str, float]]:
    """The error of a case against the scene's exact solution: its ``metric_<metric>``
    attribute (NaN when absent), and every ``metric_*`` attribute by name."""
    metrics = {k[len("metric_"):]: _float(v) for k, v in attrs.items()
               if k.startswith("metric_")}
    return metrics.get(metric, math.nan), metrics


def _float(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def observed_order(spacing: np.ndarray, error: np.ndarray) -> float:
    """Least-squares slope p of log(error) against log(mean spacing): error ~ dx^p.
    NaN with fewer than two finite positive points."""
    dx = np.asarray(spacing, float)
    e = np.asarray(error, float)
    ok = np.isfinite(dx) & np.isfinite(e) & (dx > 0) & (e > 0)
    if ok.sum() < 2 or np.unique(dx[ok]).size < 2:
        return math.nan
    slope, _ = np.polyfit(np.log(dx[ok]), np.log(e[ok]), 1)
    return float(slope)
