"""One simulation from a resolved configuration: build, step, watch, record.

A :class:`Simulation` builds the plugins and the scene from a :class:`RunConfig`, advances
the :class:`~sphlab.stepper.ISPHStepper` to ``t_end``, records the time series and the
snapshots, stops a diverging run with its reason, and returns the run dataset.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from . import registry
from .config import RunConfig
from .interfaces import Kernel, Laplacian, Scene, SceneSetup, Solver
from .stepper import ISPHStepper, Numerics, State, StepReport

#: time-series variables of the run dataset: name -> (units, long_name)
TIME_VARS: dict[str, tuple[str, str]] = {
    "max_speed": ("m s-1", "maximum particle speed"),
    "kinetic_energy": ("J m-1", "total kinetic energy sum m v^2 / 2 (per unit depth)"),
    "divergence_before": ("s-1", "RMS SPH velocity divergence of v* (before projection)"),
    "divergence_after": ("s-1", "RMS SPH velocity divergence of v^{t+1} (after projection)"),
    "density_error": ("1", "max over particles of |rho_summation / rho_0 - 1|"),
    "solver_iterations": ("1", "iterations of the pressure solve"),
    "solver_residual": ("1", "final relative residual of the pressure solve"),
    "solver_seconds": ("s", "wall time of the pressure solve"),
    "setup_seconds": ("s", "wall time of the solver set-up (preconditioner, hierarchy)"),
    "neighbour_seconds": ("s", "wall time of the neighbour search and images"),
    "operator_seconds": ("s", "wall time of the SPH operators and PPE assembly"),
    "step_seconds": ("s", "wall time of the whole step"),
    "cfl": ("1", "CFL number max|v| dt / dx"),
}

SNAPSHOT_VARS: dict[str, tuple[str, str]] = {
    "x": ("m", "particle x position"),
    "y": ("m", "particle y position"),
    "u": ("m s-1", "particle x velocity"),
    "v": ("m s-1", "particle y velocity"),
    "p": ("Pa", "pressure (defined up to a constant; zero mean)"),
    "phase": ("1", "phase label (0 = first fluid)"),
}


class BadInitialState(ValueError):
    """The scene produced an unusable initial state (NaN, particles outside the box)."""


@dataclass
class RunStatus:
    status: str = "ok"  # ok | diverged | failed | interrupted
    reason: str = ""
    step: int = -1
    particles: list[int] = field(default_factory=list)


def make_plugins(cfg: RunConfig) -> tuple[Kernel, Laplacian, Solver, Scene]:
    """Instantiate the four plugins named in the configuration."""
    kernel = registry.create("kernels", cfg.kernel.name, **cfg.plugin_params("kernel"))
    lap = registry.create("laplacians", cfg.laplacian.name, **cfg.plugin_params("laplacian"))
    solver = registry.create("solvers", cfg.solver.name, **cfg.plugin_params("solver"))
    scene = registry.create("scenes", cfg.scene.name, **cfg.plugin_params("scene"))
    return kernel, lap, solver, scene  # type: ignore[return-value]


def numerics_from(cfg: RunConfig) -> Numerics:
    n = cfg.numerics
    return Numerics(divergence_weight=n.divergence_weight,
                    pressure_gradient=n.pressure_gradient, ghost_velocity=n.ghost_velocity,
                    boundary_layer=n.boundary_layer, viscosity_eta=n.viscosity_eta,
                    geometry=n.geometry, two_phase=n.two_phase,
                    shifting=cfg.shifting.method,
                    shifting_coefficient=cfg.shifting.coefficient)


def validate_setup(setup: SceneSetup) -> None:
    """Reject NaN fields and particles outside the box before anything runs."""
    for name in ("x", "v", "m", "rho", "mu"):
        a = np.asarray(getattr(setup, name), dtype=float)
        if not np.all(np.isfinite(a)):
            raise BadInitialState(f"scene: initial field {name!r} has NaN or Inf "
                                  f"({int(np.sum(~np.isfinite(a)))} values)")
    x0, x1, y0, y1 = setup.bounds
    out = ((setup.x[:, 0] < x0) | (setup.x[:, 0] > x1) | (setup.x[:, 1] < y0)
           | (setup.x[:, 1] > y1))
    if np.any(out):
        idx = np.flatnonzero(out)[:5].tolist()
        raise BadInitialState(f"scene: {int(out.sum())} particles outside the domain "
                              f"{setup.bounds} (first indices {idx})")
    if np.any(setup.m <= 0) or np.any(setup.rho <= 0):
        raise BadInitialState("scene: masses and densities must be > 0")
    if np.any(setup.mu < 0):
        raise BadInitialState("physics.viscosity: must be >= 0")


class Simulation:
    """Builds and runs one case."""

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.kernel, self.laplacian, self.solver, self.scene = make_plugins(cfg)
        phys = cfg.physics
        self.setup = self.scene.build(cfg.particles.n, phys.viscosity, phys.gravity,
                                      seed=cfg.seed)
        if phys.viscosity_kind == "kinematic":
            # the configured value is nu; Morris's term takes mu = rho nu
            self.setup.mu = self.setup.mu * self.setup.rho
        validate_setup(self.setup)
        self.h = cfg.kernel.h_ratio * self.setup.dx
        self.dt = cfg.time.dt
        self.stepper = ISPHStepper(self.setup, self.kernel, self.laplacian, self.solver,
                                   self.dt, self.h, numerics_from(cfg))
        self.state = State(x=self.setup.x.copy(), v=self.setup.v.copy(),
                           p=np.zeros(self.setup.n))
        self.n_steps = int(round(cfg.time.t_end / self.dt))
        self.snap_every = max(1, int(round(cfg.time.output_every / self.dt)))
        self.records: dict[str, list] = {k: [] for k in ("time", *TIME_VARS)}
        self.diag_records: dict[str, list] = {}
        self.snapshots: list[dict[str, np.ndarray]] = []
        self.snap_times: list[float] = []
        self.status = RunStatus()
        self._unconverged = 0

    # ---------------------------------------------------------------- recording
    def kinetic_energy(self) -> float:
        return float(0.5 * np.sum(self.setup.m * np.sum(self.state.v**2, axis=1)))

    def record(self, rep: StepReport | None) -> None:
        v = self.state.v
        speed = np.sqrt(np.sum(v * v, axis=1))
        r = self.records
        r["time"].append(self.state.t)
        r["max_speed"].append(float(np.max(speed)) if speed.size else 0.0)
        r["kinetic_energy"].append(self.kinetic_energy())
        r["cfl"].append(r["max_speed"][-1] * self.dt / self.setup.dx)
        rep = rep or StepReport()
        for k in ("divergence_before", "divergence_after", "density_error",
                  "solver_iterations", "solver_residual", "solver_seconds", "setup_seconds",
                  "neighbour_seconds", "operator_seconds", "step_seconds"):
            r[k].append(getattr(rep, k))
        for k, val in self.scene.diagnostics(self.state, self.setup).items():
            self.diag_records.setdefault(k, []).append(float(val))

    def snapshot(self) -> None:
        s = self.state
        self.snap_times.append(s.t)
        self.snapshots.append({"x": s.x[:, 0].copy(), "y": s.x[:, 1].copy(),
                               "u": s.v[:, 0].copy(), "v": s.v[:, 1].copy(),
                               "p": s.p.copy(), "phase": self.setup.phase.copy()})

    # ---------------------------------------------------------------- watching
    def check(self, rep: StepReport) -> RunStatus | None:
        """The divergence checks of one step; a status when the run must stop."""
        c = self.cfg.checks
        s = self.state
        step = s.step
        for name, a in (("x", s.x), ("v", s.v), ("p", s.p)):
            bad = ~np.isfinite(a)
            if bad.any():
                idx = np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))
                return RunStatus("diverged", f"NaN or Inf in {name}", step, idx[:20].tolist())
        speed = np.sqrt(np.sum(s.v**2, axis=1))
        cfl = float(speed.max()) * self.dt / self.setup.dx if speed.size else 0.0
        if cfl > c.cfl_max:
            idx = np.argsort(speed)[::-1][:20]
            return RunStatus("diverged", f"CFL number {cfl:.3g} above checks.cfl_max = "
                             f"{c.cfl_max}", step, idx.tolist())
        if rep.max_outside > c.outside_tolerance:
            return RunStatus("diverged", f"particles left the domain ({rep.n_reflected} "
                             f"crossed a wall, deepest {rep.max_outside:.3g} dx > "
                             f"checks.outside_tolerance = {c.outside_tolerance})", step, [])
        if rep.density_error > c.density_error_max:
            return RunStatus("diverged", f"density error {rep.density_error:.3g} above "
                             f"checks.density_error_max = {c.density_error_max}", step, [])
        self._unconverged = 0 if rep.solver_converged else self._unconverged + 1
        if self._unconverged >= c.solver_failures_max:
            return RunStatus("failed", f"pressure solver did not reach rtol in "
                             f"{self._unconverged} consecutive steps (last residual "
                             f"{rep.solver_residual:.3g}, info {rep.solver_info})", step, [])
        return None

    # ---------------------------------------------------------------- running
    def run(self, progress: bool | None = None) -> RunStatus:
        """Run to t_end (or until a check stops it); returns the final status."""
        if progress is None:
            progress = sys.stderr.isatty()
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=self.n_steps, unit="step", desc=self.cfg.scene.name,
                       dynamic_ncols=True)
        if not self.records["time"]:
            self.record(None)
            self.snapshot()
        t_wall = time.perf_counter()
        try:
            while self.state.step < self.n_steps:
                rep = self.stepper.step(self.state)
                stop = self.check(rep)
                k = self.state.step
                if k % self.cfg.time.record_every == 0 or stop or k == self.n_steps:
                    self.record(rep)
                if k % self.snap_every == 0 or k == self.n_steps or stop:
                    if stop is None or math.isfinite(float(np.sum(self.state.x))):
                        self.snapshot()
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(t=f"{self.state.t:.3f}", it=rep.solver_iterations,
                                    refresh=False)
                if stop is not None:
                    self.status = stop
                    break
        except KeyboardInterrupt:
            self.status = RunStatus("interrupted", "stopped by the user (Ctrl-C)",
                                    self.state.step)
        finally:
            if bar is not None:
                bar.close()
        self.wall_seconds = time.perf_counter() - t_wall
        return self.status

    def dataset(self):
        """The run dataset (see INTERFACE.md)."""
        from .output import run_dataset

        return run_dataset(self)
