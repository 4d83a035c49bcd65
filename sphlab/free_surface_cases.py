"""Free-surface validation cases of the box scene (``scene.reference``) and their figures.

- ``dam_break``: a column of width a and height n^2 a (``scene.fill``: one rectangle in the
  lower-left corner) released at t = 0 under gravity. Diagnostics: the surge-front
  position (the largest x of a particle plus dx/2), the front of the connected fluid
  body (the same for the largest group of particles linked by distances below 1.5 dx, so
  that a particle thrown ahead of the surge is not the front) and the number of
  particles ahead of it, and the residual column height at the
  back wall (the top of the contiguous column of particles within dx of the left wall).
  Metrics: Z = front / a against Martin & Moyce (1952) and Koshizuka & Oka (1996) at
  their times T = t sqrt(2 g / a) <= ``T_MAX``, the height / (n^2 a) against Martin &
  Moyce at tau = t sqrt(g / a) (sphlab/data/README.md for the tables' provenance).
- ``still_tank``: water at rest under a free surface (``scene.fill``: the lower part of
  the box, the top open). Diagnostics: the RMS and max of p - rho g (H_s - y) relative to
  rho g H, with H_s the mean height of the detected surface particles (where the
  Dirichlet condition p = 0 holds), and against the nominal surface H (the fill's top).
  Metrics: those at the end; the largest speed / sqrt(g H) at the end.
- ``elliptic_drop``: a circular drop of radius R with the straining velocity
  u = -A0 (x - cx), v = A0 (y - cy) and no body force (Monaghan 1994; Colagrossi &
  Landrini 2003 without surface tension). An incompressible inviscid drop stays an
  ellipse with semi-axes a (along x) and b = R^2 / a, the velocity u = -A x, v = A y with
  dA/dt = A^2 (a^2 - b^2) / (a^2 + b^2), da/dt = -A a (p = 0 on the ellipse). The SPH
  semi-axes are measured from the second moments, a = 2 sqrt(<(x - x_c)^2>) (exact for a
  uniform ellipse), scaled by their initial value to remove the placement's offset.
"""

from __future__ import annotations

import math
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

#: the dam break's metrics use the experimental points up to this T = t sqrt(2 g / a)
T_MAX = 3.0


# --------------------------------------------------------------------------- data
def _table(name: str) -> tuple[np.ndarray, np.ndarray]:
    text = resources.files("sphlab").joinpath("data", name).read_text()
    rows = [line for line in text.splitlines() if line and not line.startswith("#")]
    data = np.array([[float(c) for c in r.split(",")] for r in rows[1:]])
    return data[:, 0], data[:, 1]


def martin_moyce_front() -> tuple[np.ndarray, np.ndarray]:
    """(T = t sqrt(2g/a), Z = z/a) of Martin & Moyce (1952), n^2 = 2."""
    return _table("martin_moyce1952_surge_front.csv")


def martin_moyce_height() -> tuple[np.ndarray, np.ndarray]:
    """(tau = t sqrt(g/a), eta = height / (2a)) of Martin & Moyce (1952), n^2 = 2."""
    return _table("martin_moyce1952_column_height.csv")


def koshizuka_oka_front() -> tuple[np.ndarray, np.ndarray]:
    """(T = t sqrt(2g/L), z/L) of Koshizuka & Oka (1996)."""
    return _table("koshizuka_oka1996_surge_front.csv")


#: Lobovsky et al. (2014), H = 300 mm: sensor -> its height on the far wall / H
LOBOVSKY_SENSORS = {1: 0.01, 3: 0.1, 4: 8.0 / 30.0}
#: their geometry: tank length / H, column length / H
LOBOVSKY_TANK, LOBOVSKY_COLUMN = 1.61 / 0.3, 0.6 / 0.3
#: a sensor counts as wet once p / (rho g H) exceeds this (the experiment's records
#: start at 0.00-0.02)
ARRIVAL_PRESSURE = 0.1


def lobovsky_wall_pressure(sensor: int) -> tuple[np.ndarray, np.ndarray]:
    """(tau = t sqrt(g/H), p / (rho g H)) at a sensor of Lobovsky et al. (2014)."""
    return _table(f"lobovsky2014_wall_pressure_sensor{sensor}.csv")


def is_lobovsky_geometry(bounds, a: float, height: float) -> bool:
    """Whether the box and the column are Lobovsky et al.'s, to 1 %."""
    x0, x1 = bounds[0], bounds[1]
    return (abs((x1 - x0) / height / LOBOVSKY_TANK - 1.0) < 0.01
            and abs(a / height / LOBOVSKY_COLUMN - 1.0) < 0.01)


def lobovsky_probes(ds: Any, bounds, height: float) -> dict[int, int]:
    """Sensor -> index of the run's probe that sits at it: on the far wall (within one
    particle spacing of it) at the sensor's height (within 0.005 H)."""
    if "probe_x" not in ds or not ds.sizes.get("probe", 0):
        return {}
    dx = float(ds.attrs.get("dx", 0.0)) or 0.01 * height
    px, py = ds["probe_x"].values, ds["probe_y"].values - bounds[2]
    out = {}
    for sensor, zeta in LOBOVSKY_SENSORS.items():
        hit = np.flatnonzero((bounds[1] - px <= dx) & (np.abs(py / height - zeta) <= 0.005))
        if hit.size:
            out[sensor] = int(hit[0])
    return out


def _arrival(tau: np.ndarray, p: np.ndarray) -> float:
    wet = np.flatnonzero(np.nan_to_num(p, nan=0.0) > ARRIVAL_PRESSURE)
    return float(tau[wet[0]]) if wet.size else float("nan")


def impact_pressure_metrics(ds: Any, bounds, height: float, g: float, rho: float
                            ) -> dict[str, float]:
    """The far-wall pressure at Lobovsky et al.'s sensors against the experiment, for each
    sensor a probe sits at: arrival (first tau with p / (rho g H) > ARRIVAL_PRESSURE) minus
    the experiment's, in units of sqrt(H/g); the peak p / (rho g H) over the run's time
    range over the experiment's peak over the same range; and the time average from the
    experiment's arrival + 0.5 to the run's end against the experiment's (relative error;
    a dry probe reads 0), where that window is at least 0.2 long."""
    out: dict[str, float] = {}
    t = ds["time"].values
    tau = t * math.sqrt(g / height)
    for sensor, k in lobovsky_probes(ds, bounds, height).items():
        p = ds["probe_pressure"].values[:, k] / (rho * g * height)
        tau_e, p_e = lobovsky_wall_pressure(sensor)
        arr_e = _arrival(tau_e, p_e)
        out[f"impact_arrival_error_sensor{sensor}"] = _arrival(tau, p) - arr_e
        span = tau_e <= tau[-1]
        out[f"impact_peak_ratio_sensor{sensor}"] = (
            float(np.nanmax(p)) / float(np.max(p_e[span])) if span.any() else float("nan"))
        lo, hi = arr_e + 0.5, min(float(tau[-1]), float(tau_e[-1]))
        if hi - lo >= 0.2:  # time averages over the window (the records are not uniform)
            grid = np.linspace(lo, hi, 400)
            mean_e = float(np.mean(np.interp(grid, tau_e, p_e)))
            mean = float(np.mean(np.interp(grid, tau, np.nan_to_num(p, nan=0.0))))
            out[f"impact_mean_error_sensor{sensor}"] = mean / mean_e - 1.0
    return out


def impact_figure(ds: Any, bounds, height: float, g: float, rho: float, path: Path
                  ) -> Path | None:
    """The far-wall pressure at Lobovsky et al.'s sensors: the run against the experiment."""
    import matplotlib.pyplot as plt

    sensors = lobovsky_probes(ds, bounds, height)
    if not sensors:
        return None
    tau = ds["time"].values * math.sqrt(g / height)
    fig, axes = plt.subplots(1, len(sensors), figsize=(4.2 * len(sensors), 3.4),
                             squeeze=False, constrained_layout=True)
    for ax, (sensor, k) in zip(axes.flat, sensors.items(), strict=True):
        tau_e, p_e = lobovsky_wall_pressure(sensor)
        ax.plot(tau_e, p_e, "k-", lw=1.2, label="Lobovsky et al. 2014")
        ax.plot(tau, ds["probe_pressure"].values[:, k] / (rho * g * height), "C0-", lw=0.8,
                label="SPH")
        ax.set_xlim(0.0, max(float(tau[-1]), 3.0) * 1.05)
        ax.set_title(f"sensor {sensor}: y = {LOBOVSKY_SENSORS[sensor]:.3g} H", fontsize=9)
        ax.set_xlabel("tau = t sqrt(g/H)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes.flat[0].set_ylabel("p / (rho g H)")
    fig.suptitle(f"far-wall pressure, H/dx = {height / float(ds.attrs['dx']):.0f}, "
                 f"N = {ds.sizes['particle']}", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- dam break
def dam_break_diagnostics(x: np.ndarray, bounds, dx: float) -> dict[str, float]:
    """Front position (the largest particle x plus dx/2) and the residual column height
    at the back wall: the top of the contiguous column of particles within one spacing
    of the wall (walking up from the floor, a gap above 2.5 dx ends it, so a particle
    thrown up the wall does not count), plus dx/2, m. (The fluid area of a strip at the
    wall over its width, used before, does not fall with the column: the particles in
    the strip spread sideways and stay in it.)"""
    x0, _, y0, _ = bounds
    ys = np.sort(x[x[:, 0] - x0 < dx, 1] - y0)
    stops = np.flatnonzero(np.diff(np.concatenate([[0.0], ys])) > 2.5 * dx)
    n_column = int(stops[0]) if stops.size else ys.size  # particles below the first gap
    height = float(ys[n_column - 1] + 0.5 * dx) if n_column else float("nan")
    out = {"front_position": float(np.max(x[:, 0]) - x0 + 0.5 * dx),
           "column_height": height}
    front_body, ahead = body_front(x, dx)
    out["front_position_body"] = float(front_body - x0 + 0.5 * dx)
    out["front_particles_ahead"] = float(ahead)
    return out


#: the link length of the connected fluid body (units of dx): two particles closer than
#: this belong to one body
BODY_LINK = 1.5


def body_front(x: np.ndarray, dx: float, link: float = BODY_LINK) -> tuple[float, int]:
    """The front of the connected fluid body: the largest x of the largest group of
    particles connected by links shorter than ``link`` dx (a particle thrown ahead of
    the surge, with no neighbour within that distance, is a group of its own), and the
    number of particles beyond it (those ahead of the body: 0 while the front is the
    body's). (largest x, count)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = len(x)
    if n == 0:
        return float("nan"), 0
    pairs = cKDTree(x).query_pairs(r=link * dx, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    body = label == np.argmax(np.bincount(label))
    front = float(np.max(x[body, 0]))
    return front, int(np.count_nonzero(x[:, 0] > front))


def _compare(t_model: np.ndarray, q_model: np.ndarray, t_exp: np.ndarray,
             q_exp: np.ndarray, t_max: float) -> tuple[float, float, int]:
    """Max and RMS of |q_model(t_exp) - q_exp| / q_exp over the points t_exp <= t_max
    within the model's time range (linear interpolation in time), and their count."""
    sel = (t_exp <= t_max + 1e-12) & (t_exp >= t_model[0]) & (t_exp <= t_model[-1])
    if not np.any(sel):
        return float("nan"), float("nan"), 0
    rel = np.abs(np.interp(t_exp[sel], t_model, q_model) - q_exp[sel]) / q_exp[sel]
    return float(np.max(rel)), float(np.sqrt(np.mean(rel**2))), int(sel.sum())


def _time_offset(T: np.ndarray, Z: np.ndarray, T_e: np.ndarray, Z_e: np.ndarray,
                 t_max: float) -> tuple[float, float]:
    """The time lead dT (in units of T) of the model's front over the experiment's that
    minimises the RMS relative error of Z_model(T_e - dT) against Z_e over the points
    1 <= T_e <= t_max (the early points are left out: there the front has barely moved),
    searched on [-1, 1] in steps of 0.005, and the max error with it. A positive dT: the
    model is ahead by a constant time, as the experiments' gate opening would make it."""
    sel = (T_e >= 1.0) & (T_e <= t_max + 1e-12)
    best = (float("nan"), float("inf"), float("nan"))
    for dT in np.arange(-1.0, 1.0 + 1e-9, 0.005):
        Ts = T_e[sel] - dT
        if not sel.any() or Ts.min() < T[0] or Ts.max() > T[-1]:
            continue
        rel = np.abs(np.interp(Ts, T, Z) - Z_e[sel]) / Z_e[sel]
        rms = float(np.sqrt(np.mean(rel**2)))
        if rms < best[1]:
            best = (float(dT), rms, float(rel.max()))
    return best[0], best[2]


def dam_break_metrics(ds: Any, a: float, height: float, g: float,
                      t_max: float = T_MAX) -> dict[str, float]:
    """Errors of the front and the column height against the experiments (relative)."""
    t = ds["time"].values
    ok = np.isfinite(ds["front_position"].values)
    t, front = t[ok], ds["front_position"].values[ok]
    col = ds["column_height"].values[ok]
    body = ds["front_position_body"].values[ok] if "front_position_body" in ds else None
    T = t * math.sqrt(2.0 * g / a)
    tau = t * math.sqrt(g / a)
    out: dict[str, float] = {}
    for name, (T_e, Z_e) in (("martin_moyce", martin_moyce_front()),
                             ("koshizuka_oka", koshizuka_oka_front())):
        mx, rms, n = _compare(T, front / a, T_e, Z_e, t_max)
        out[f"front_error_{name}_max"], out[f"front_error_{name}_rms"] = mx, rms
        out[f"front_points_{name}"] = n
        dT, mx_off = _time_offset(T, front / a, T_e, Z_e, t_max)
        out[f"front_time_offset_{name}"], out[f"front_error_{name}_offset_max"] = dT, mx_off
        if body is not None:  # the front of the connected body (datasets since session 10)
            mx, rms, _ = _compare(T, body / a, T_e, Z_e, t_max)
            out[f"front_body_error_{name}_max"], out[f"front_body_error_{name}_rms"] = mx, rms
            dT, mx_off = _time_offset(T, body / a, T_e, Z_e, t_max)
            out[f"front_body_time_offset_{name}"] = dT
            out[f"front_body_error_{name}_offset_max"] = mx_off
    tau_e, eta_e = martin_moyce_height()
    mx, rms, n = _compare(tau, col / height, tau_e, eta_e, t_max / math.sqrt(2.0))
    out["height_error_martin_moyce_max"], out["height_error_martin_moyce_rms"] = mx, rms
    out["height_points_martin_moyce"] = n
    if "front_particles_ahead" in ds:  # the most particles ahead of the body, T <= t_max
        ahead = ds["front_particles_ahead"].values[ok][T <= t_max + 1e-12]
        out["front_particles_ahead_max"] = float(np.max(ahead)) if ahead.size else 0.0
    out["T_end"] = float(T[-1]) if T.size else float("nan")
    return out


def dam_break_figure(ds: Any, a: float, height: float, g: float, path: Path) -> Path:
    """Front Z(T) and height eta(tau) against the experiments."""
    import matplotlib.pyplot as plt

    t = ds["time"].values
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), constrained_layout=True)
    T = t * math.sqrt(2 * g / a)
    axes[0].plot(T, ds["front_position"].values / a, "C0-", label="SPH")
    if "front_position_body" in ds:
        axes[0].plot(T, ds["front_position_body"].values / a, "C2--", lw=1.0,
                     label="SPH, connected body")
    for (T_e, Z_e), lab, mk in ((martin_moyce_front(), "Martin & Moyce 1952", "ks"),
                                (koshizuka_oka_front(), "Koshizuka & Oka 1996", "r^")):
        axes[0].plot(T_e, Z_e, mk, mfc="none", ms=5, label=lab)
    axes[0].set_xlabel("T = t sqrt(2g/a)")
    axes[0].set_ylabel("Z = front / a")
    axes[0].axvline(T_MAX, color="0.6", ls=":", lw=1)
    tau = t * math.sqrt(g / a)
    axes[1].plot(tau, ds["column_height"].values / height, "C0-", label="SPH")
    tau_e, eta_e = martin_moyce_height()
    axes[1].plot(tau_e, eta_e, "ks", mfc="none", ms=5, label="Martin & Moyce 1952")
    axes[1].set_xlim(0, max(float(tau[-1]), 0.1) * 1.05)
    axes[1].set_xlabel("tau = t sqrt(g/a)")
    axes[1].set_ylabel("column height / (n^2 a)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ferr = ds.attrs.get("metric_front_error_martin_moyce_max", float("nan"))
    herr = ds.attrs.get("metric_height_error_martin_moyce_max", float("nan"))
    fig.suptitle(f"dam break, a/dx = {a / float(ds.attrs['dx']):.0f}, N = "
                 f"{ds.sizes['particle']}: front error (max, T <= {T_MAX:g}) {ferr:.3g}, "
                 f"height error {herr:.3g}", fontsize=10)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- still tank
def still_tank_errors(y: np.ndarray, p: np.ndarray, rho: np.ndarray, g: float,
                      H: float, surface: np.ndarray | None, y0: float) -> dict[str, float]:
    """RMS and max of p - rho g (H_ref - y) relative to rho g (H - y0): H_ref the mean
    height of the surface particles (``surface``) and the nominal H."""
    scale = float(np.mean(rho)) * g * (H - y0) or 1.0
    out = {}
    if surface is not None and len(surface) != len(y):
        surface = None
    H_s = float(np.mean(y[surface])) if surface is not None and surface.any() else H
    for tag, H_ref in (("", H_s), ("_nominal", H)):
        err = p - rho * g * (H_ref - y)
        out[f"pressure_rms_error{tag}"] = float(np.sqrt(np.mean(err**2)) / scale)
        out[f"pressure_max_error{tag}"] = float(np.max(np.abs(err)) / scale)
    out["surface_height"] = H_s
    return out


# --------------------------------------------------------------------------- the drop
def elliptic_drop_semi_axis(t: np.ndarray, R: float, A0: float) -> np.ndarray:
    """Exact semi-axis a(t) along x of the inviscid drop (m), b = R^2 / a."""
    from scipy.integrate import solve_ivp

    t = np.atleast_1d(np.asarray(t, dtype=float))

    def rhs(_t, y):
        a, A = y
        b = R * R / a
        return [-A * a, A * A * (a * a - b * b) / (a * a + b * b)]

    t_end = float(np.max(t)) if t.size else 0.0
    if t_end <= 0:
        return np.full(t.shape, R)
    sol = solve_ivp(rhs, (0.0, t_end), [R, A0], t_eval=np.sort(t), rtol=1e-11, atol=1e-13)
    out = np.empty_like(t)
    out[np.argsort(t)] = sol.y[0]
    return out


def drop_semi_axes(x: np.ndarray, V: np.ndarray) -> tuple[float, float]:
    """(a, b) = 2 sqrt of the volume-weighted second moments about the centroid (m)."""
    c = np.average(x, axis=0, weights=V)
    d = x - c
    return (2.0 * math.sqrt(float(np.average(d[:, 0] ** 2, weights=V))),
            2.0 * math.sqrt(float(np.average(d[:, 1] ** 2, weights=V))))


def drop_metrics(ds: Any, R: float, A0: float) -> dict[str, float]:
    """Errors of a(t) / a(0) against the exact a(t) / R over the run and at the end."""
    t = ds["time"].values
    a = ds["semi_axis_a"].values
    ok = np.isfinite(a)
    t, a = t[ok], a[ok]
    a_ex = elliptic_drop_semi_axis(t, R, A0) / R
    rel = np.abs(a / a[0] - a_ex) / a_ex
    return {"semi_axis_error_end": float(rel[-1]), "semi_axis_error_max": float(np.max(rel)),
            "semi_axis_exact_end": float(a_ex[-1] * R),
            "semi_axis_end": float(a[-1] / a[0] * R)}


def drop_figure(ds: Any, R: float, A0: float, path: Path) -> Path:
    import matplotlib.pyplot as plt

    t = ds["time"].values
    fig, ax = plt.subplots(figsize=(5.5, 3.8), constrained_layout=True)
    a = ds["semi_axis_a"].values
    ax.plot(t, a / a[0] * R, "C0-", label="SPH a (second moment)")
    ax.plot(t, ds["semi_axis_b"].values / ds["semi_axis_b"].values[0] * R, "C1-",
            label="SPH b")
    a_ex = elliptic_drop_semi_axis(t, R, A0)
    ax.plot(t, a_ex, "k--", label="exact a")
    ax.plot(t, R * R / a_ex, "k:", label="exact b = R^2/a")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("semi-axis (m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    err = ds.attrs.get("metric_semi_axis_error_end", float("nan"))
    ax.set_title(f"elliptic drop, N = {ds.sizes['particle']}: a error at the end {err:.3g}",
                 fontsize=9)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- figures
def free_surface_figures(ds: Any, outdir: Path, stem: str) -> list[Path]:
    """Generic figures of a run with a free surface or probes: snapshots coloured by
    pressure with the surface particles marked, and the probes' time series."""
    import matplotlib.pyplot as plt

    from .plotting import _bounds, _marker_size, nearest_snapshots

    out: list[Path] = []
    st = ds["snapshot_time"].values
    if "free_surface" in ds and st.size:
        idx = nearest_snapshots(ds, list(np.linspace(st[0], st[-1], 6)))
        x0, x1, y0, y1 = _bounds(ds)
        ncols = min(3, len(idx))
        nrows = int(np.ceil(len(idx) / ncols))
        aspect = (y1 - y0) / (x1 - x0)
        fig, axes = plt.subplots(nrows, ncols, figsize=(3.8 * ncols,
                                                         3.4 * nrows * aspect + 0.8),
                                 squeeze=False, constrained_layout=True)
        p_all = ds["p"].values[idx]
        vmax = float(np.nanmax(p_all)) if np.isfinite(p_all).any() else 1.0
        sc = None
        for ax, k in zip(axes.flat, idx, strict=False):
            x, y, p = ds["x"].values[k], ds["y"].values[k], ds["p"].values[k]
            s = ds["free_surface"].values[k] == 1
            size = _marker_size(ax, ds)
            sc = ax.scatter(x, y, c=p, s=size, cmap="viridis", vmin=min(0.0, float(
                np.nanmin(p_all))), vmax=vmax or 1.0, linewidths=0)
            ax.scatter(x[s], y[s], s=size * 1.5, facecolors="none", edgecolors="r",
                       linewidths=0.4)
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
            ax.set_aspect("equal")
            ax.set_title(f"t = {float(st[k]):.3g} s, {int(s.sum())} on the surface",
                         fontsize=8)
            ax.tick_params(labelsize=7)
        for ax in list(axes.flat)[len(idx):]:
            ax.axis("off")
        if sc is not None:
            fig.colorbar(sc, ax=axes, shrink=0.8, label="p (Pa)")
        fig.suptitle("pressure; red rings: free-surface particles", fontsize=10)
        path = outdir / f"{stem}_pressure_surface.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    if "probe_pressure" in ds and ds.sizes.get("probe", 0):
        t = ds["time"].values
        fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
        for k, name in enumerate(ds["probe_name"].values):
            pos = f"({float(ds['probe_x'].values[k]):.3g}, {float(ds['probe_y'].values[k]):.3g})"
            axes[0].plot(t, ds["probe_pressure"].values[:, k], lw=1, label=f"{name} {pos}")
            axes[1].plot(t, np.hypot(ds["probe_u"].values[:, k], ds["probe_v"].values[:, k]),
                         lw=1, label=str(name))
        axes[0].set_ylabel("p (Pa)")
        axes[1].set_ylabel("|v| (m/s)")
        for ax in axes:
            ax.set_xlabel("t (s)")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle("probes (first-order kernel interpolation; gaps: dry or not sampled)",
                     fontsize=10)
        path = outdir / f"{stem}_probes.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        out.append(path)
    return out
