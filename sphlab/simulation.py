"""One simulation from a resolved configuration: build, step, watch, record, checkpoint.

A :class:`Simulation` builds the plugins and the scene from a :class:`RunConfig`, advances
the :class:`~sphlab.stepper.ISPHStepper` until the simulated time reaches ``t_end``
(``self.stepper.dt`` is the step, read before every step, so it may vary), records the time
series and the snapshots (at every multiple of ``output_every`` crossed), stops a
diverging run with its reason, the step and the particles involved, writes checkpoints
(see :mod:`sphlab.checkpoint`) and returns the run dataset.

Ctrl-C and SIGTERM are deferred to the end of the step in progress (a second Ctrl-C
aborts at once); the run then stops with status ``interrupted`` and, when checkpointing,
writes a checkpoint it can be resumed from. Any exception inside the loop stops the run
with status ``failed`` and the exception as the reason (the traceback is kept).
"""

from __future__ import annotations

import contextlib
import functools
import math
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import operators as op
from . import registry
from .config import RunConfig
from .interfaces import Boundary, Kernel, Laplacian, Scene, SceneSetup, Solver
from .schema import SNAP_OUTPUT, SNAP_STOPPED, SNAPSHOT_VARS, TIME_VARS  # noqa: F401 (re-exported)
from .stepper import ISPHStepper, Numerics, State, StepReport

#: at most this many particle indices are kept for a stop
MAX_INVOLVED = 100


class BadInitialState(ValueError):
    """The scene produced an unusable initial state (NaN, particles outside the box)."""


@dataclass
class RunStatus:
    status: str = "ok"  # ok | diverged | failed | interrupted
    reason: str = ""
    step: int = -1
    particles: list[int] = field(default_factory=list)
    time: float = float("nan")  # simulated time of the stop (s)
    traceback: str = ""  # of a crash inside the loop


def make_plugins(cfg: RunConfig) -> tuple[Kernel, Laplacian, Solver, Scene]:
    """Instantiate the kernel, Laplacian, solver and scene named in the configuration
    (the wall treatment: :func:`make_boundary`)."""
    kernel = registry.create("kernels", cfg.kernel.name, **cfg.plugin_params("kernel"))
    lap = registry.create("laplacians", cfg.laplacian.name, **cfg.plugin_params("laplacian"))
    solver = make_solver(cfg)
    scene = registry.create("scenes", cfg.scene.name, **cfg.plugin_params("scene"))
    return kernel, lap, solver, scene  # type: ignore[return-value]


def make_boundary(cfg: RunConfig) -> Boundary:
    return registry.create("boundaries", cfg.boundary.name,  # type: ignore[return-value]
                           **cfg.plugin_params("boundary"))


def make_solver(cfg: RunConfig) -> Solver:
    return registry.create("solvers", cfg.solver.name, **cfg.plugin_params("solver"))  # type: ignore[return-value]


def numerics_from(cfg: RunConfig) -> Numerics:
    n = cfg.numerics
    return Numerics(divergence_weight=n.divergence_weight,
                    pressure_gradient=n.pressure_gradient,
                    boundary_layer=n.boundary_layer, viscosity_eta=n.viscosity_eta,
                    geometry=n.geometry, two_phase=n.two_phase,
                    interface_density=n.interface_density,
                    pair_backend=n.pair_backend, threads=n.threads,
                    gradient_correction=n.gradient_correction,
                    viscous_term=n.viscous_term, viscous_inner_h=n.viscous_inner_h,
                    divergence_wall_images=n.divergence_wall_images,
                    shifting=cfg.shifting.method,
                    shifting_coefficient=cfg.shifting.coefficient,
                    shifting_positions=cfg.shifting.positions,
                    shifting_interface=cfg.shifting.interface,
                    shifting_wall_images=cfg.shifting.wall_images,
                    time_scheme=cfg.time.scheme)


def validate_setup(setup: SceneSetup) -> None:
    """Reject malformed scenes (shapes, NaN fields, particles outside the box, non-positive
    masses) before anything runs; every message starts with ``scene:``."""
    try:
        x = np.asarray(setup.x, dtype=float)
        n = len(np.asarray(setup.m))
    except (TypeError, ValueError) as exc:
        raise BadInitialState(f"scene: the initial fields are not numeric arrays ({exc})"
                              ) from None
    if n == 0:
        raise BadInitialState("scene: no particles were placed")
    shapes = {"x": (n, 2), "v": (n, 2), "m": (n,), "rho": (n,), "mu": (n,), "phase": (n,)}
    for name, shape in shapes.items():
        a = np.asarray(getattr(setup, name))
        if a.shape != shape:
            raise BadInitialState(f"scene: initial field {name!r} has shape {a.shape}, "
                                  f"expected {shape}")
        if name != "phase" and a.dtype.kind not in "biuf":
            raise BadInitialState(f"scene: initial field {name!r} is not numeric "
                                  f"(dtype {a.dtype})")
    for name in ("x", "v", "m", "rho", "mu"):
        a = np.asarray(getattr(setup, name), dtype=float)
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.isfinite(a.reshape(n, -1)).all(axis=1))
            raise BadInitialState(f"scene: initial field {name!r} has NaN or Inf "
                                  f"({len(bad)} particles, first indices "
                                  f"{bad[:5].tolist()})")
    try:
        x0, x1, y0, y1 = (float(b) for b in setup.bounds)
    except (TypeError, ValueError):
        raise BadInitialState(f"scene: bounds {setup.bounds!r} must be four numbers "
                              "(x_min, x_max, y_min, y_max)") from None
    if not (all(map(math.isfinite, (x0, x1, y0, y1))) and x0 < x1 and y0 < y1):
        raise BadInitialState(f"scene: bounds {setup.bounds!r} must be finite with "
                              "x_min < x_max and y_min < y_max")
    if not (math.isfinite(float(setup.dx)) and float(setup.dx) > 0):
        raise BadInitialState(f"scene: particle spacing dx = {setup.dx!r} must be > 0")
    missing = {"left", "right", "bottom", "top"} - set(setup.sides)
    if missing:
        raise BadInitialState(f"scene: sides {sorted(missing)} have no boundary condition")
    out = (x[:, 0] < x0) | (x[:, 0] > x1) | (x[:, 1] < y0) | (x[:, 1] > y1)
    if np.any(out):
        idx = np.flatnonzero(out)[:5].tolist()
        raise BadInitialState(f"scene: {int(out.sum())} particles outside the domain "
                              f"{tuple(setup.bounds)} (first indices {idx})")
    if np.any(np.asarray(setup.m) <= 0) or np.any(np.asarray(setup.rho) <= 0):
        raise BadInitialState("scene: masses and densities must be > 0")
    if np.any(np.asarray(setup.mu) < 0):
        raise BadInitialState("physics.viscosity: must be >= 0")


class _DeferredSignals:
    """Within the block, SIGINT and SIGTERM only set ``requested`` (the run stops cleanly
    after the step in progress); a second SIGINT raises KeyboardInterrupt at once.
    Signal handlers can only be installed in the main thread: elsewhere this is a no-op
    and a KeyboardInterrupt is handled by the loop as a hard stop."""

    def __init__(self) -> None:
        self.requested: str = ""
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = {signal.SIGINT: "Ctrl-C (SIGINT)",
                          signal.SIGTERM: "SIGTERM"}.get(signum, f"signal {signum}")
        print(f"\nsphlab: {self.requested} received: stopping after this step "
              "(press Ctrl-C again to abort at once)", file=sys.stderr)

    def __enter__(self) -> _DeferredSignals:
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                try:
                    self._old[sig] = signal.signal(sig, self._handler)
                except (ValueError, OSError):  # pragma: no cover - exotic platforms
                    pass
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


class Simulation:
    """Builds and runs one case.

    Public: ``cfg``, ``setup``, ``state``, ``stepper``, the plugins, ``records`` (time
    series lists, key ``time`` and :data:`TIME_VARS`), ``diag_records`` (scene
    diagnostics), ``snapshots``/``snap_times``, ``status``; :meth:`run`, :meth:`dataset`,
    :meth:`write_checkpoint`, :meth:`restore`.
    """

    def __init__(self, cfg: RunConfig) -> None:
        self.cfg = cfg
        self.kernel, self.laplacian, self.solver, self.scene = make_plugins(cfg)
        phys = cfg.physics
        self.setup = self.scene.build(cfg.particles.n, phys.viscosity, phys.gravity,
                                      seed=cfg.seed)
        validate_setup(self.setup)
        if phys.viscosity_kind == "kinematic":
            # the configured value is nu; Morris's term takes mu = rho nu
            self.setup.mu = self.setup.mu * self.setup.rho
        self.h = cfg.kernel.h_ratio * self.setup.dx
        self.dt = cfg.time.dt  # the configured (nominal) step; the step taken is stepper.dt
        self.boundary = make_boundary(cfg)
        from .free_surface import FreeSurface
        from .probes import Probes

        self.free_surface = FreeSurface(**cfg.free_surface.model_dump())
        self.stepper = ISPHStepper(self.setup, self.kernel, self.laplacian, self.solver,
                                   self.dt, self.h, numerics_from(cfg), self.boundary,
                                   free_surface=self.free_surface)
        try:
            self.probes = Probes(cfg.probes, self.setup.bounds)
        except ValueError as exc:
            raise BadInitialState(str(exc)) from None
        #: free surfaces and open sides (sphlab.free_surface): the original index of each
        #: particle still in the domain, the set-up at t = 0 (the dataset's particle
        #: dimension) and the series of removed / surface particles
        self.ids = np.arange(self.setup.n)
        self._setup_fingerprint: str | None = None  # of the set-up at t = 0 (lazy)
        self.setup0 = {k: np.array(getattr(self.setup, k)) for k in ("m", "rho", "mu")}
        self.open_sides = [s for s, side in self.setup.sides.items() if side.kind == "open"]
        self.fs_records: dict[str, list] = (
            {"n_removed": [], "n_free_surface": [], "n_particles_active": []}
            if (self.open_sides or self.free_surface.active) else {})
        self.state = State(x=self.setup.x.copy(), v=self.setup.v.copy(),
                           p=np.zeros(self.setup.n))
        #: (sigma, limit) of the Fickian shift at t = 0 (ISPHStepper.shift_sigma), None
        #: without it; ``sphlab run`` warns when sigma is above the limit
        self.shift_sigma_initial = self.stepper.shift_sigma(self.state.v)
        #: simulated-time tolerance: a time within it of a target counts as reaching it
        self.t_tol = 1e-6 * cfg.time.dt
        self.n_steps = max(1, math.ceil((cfg.time.t_end - self.t_tol) / self.dt))
        self.records: dict[str, list] = {k: [] for k in ("time", *TIME_VARS)}
        self.diag_records: dict[str, list] = {}
        self.snapshots: list[dict[str, np.ndarray]] = []
        self.snap_times: list[float] = []
        self.snap_flags: list[int] = []
        self.status = RunStatus()
        self.wall_seconds = 0.0
        self.resumed_at: list[int] = []
        self.rng: np.random.Generator | None = None  # none used by the loop today
        self._unconverged = 0
        self._next_snap = 0  # index k of the next output time k * output_every
        self._last_dt = self.dt
        self._solver_setup_matrix: Any = None
        self._solver_setup_rng: Any = None
        # pyamg draws from NumPy's legacy global RNG (random start vectors of its spectral
        # radius estimates): the run owns a stream of its own, seeded by cfg.seed, swapped
        # in while it steps, so results do not depend on who else used np.random
        self._np_rng_state: Any = np.random.RandomState(cfg.seed).get_state()
        self._rng_active = False
        self._watch_solver()
        self.energy_available = self._energy_available()
        self.energy_budget = self._energy_budget()
        self.checkpoint_path: Path | None = None
        self.output_path: Path | None = None

    # ---------------------------------------------------------------- solver state
    def _watch_solver(self) -> None:
        """Remember the last matrix the solver was set up with: a checkpoint stores it
        and a resumed run sets a fresh solver up with it, so the preconditioner the
        resumed steps see is the one the uninterrupted run had (see checkpoint.py)."""
        orig = self.solver.setup

        @functools.wraps(orig)
        def setup(A, *args, **kwargs):
            rng = np.random.get_state()
            out = orig(A, *args, **kwargs)
            self._solver_setup_rng = rng
            # a solver that keeps its own set-up matrix is asked for it at a checkpoint;
            # for any other the run keeps a copy (a matrix could be refilled in place)
            self._solver_setup_matrix = None if self._kept_setup_matrix() is not None else (
                A.copy() if hasattr(A, "copy") else A)
            return out

        self.solver.setup = setup  # type: ignore[method-assign]

    def _kept_setup_matrix(self) -> Any:
        keeper = getattr(self.solver, "setup_matrix", None)
        return keeper() if callable(keeper) else None

    def solver_setup_matrix(self) -> Any:
        """The matrix the solver's current set-up was made from (for checkpoints): the
        solver's own (:meth:`sphlab.interfaces.Solver.setup_matrix`), else the run's copy
        of the last matrix it set the solver up with; None before the first set-up."""
        kept = self._kept_setup_matrix()
        return kept if kept is not None else self._solver_setup_matrix

    def replace_solver(self, solver: Solver) -> None:
        """Use another solver instance from now on (the stepper's too)."""
        self.solver = solver
        self.stepper.solver = solver
        self._solver_setup_matrix = None
        self._watch_solver()

    @contextlib.contextmanager
    def own_global_rng(self):
        """Swap the run's stream of NumPy's global RNG in for the duration of the block."""
        if self._rng_active:
            yield
            return
        outer = np.random.get_state()
        np.random.set_state(self._np_rng_state)
        self._rng_active = True
        try:
            yield
        finally:
            self._np_rng_state = np.random.get_state()
            self._rng_active = False
            np.random.set_state(outer)

    def global_rng_state(self) -> Any:
        """The run's global-RNG stream state now (``np.random.get_state()`` format)."""
        return np.random.get_state() if self._rng_active else self._np_rng_state

    # ---------------------------------------------------------------- recording
    def kinetic_energy(self) -> float:
        return float(0.5 * np.sum(self.setup.m * np.sum(self.state.v**2, axis=1)))

    def _energy_available(self) -> float:
        """Energy the flow can draw on: initial kinetic + M |g| H (H the box diagonal)
        + M U_wall^2 / 2, and, for a body force along a periodic direction (a driven
        channel), M (g_periodic t_end)^2 / 2 (it cannot accelerate the fluid faster than
        g t_end); a kinetic energy far above it is a blow-up."""
        s = self.setup
        M = float(np.sum(s.m))
        g_vec = np.zeros(2) if s.gravity is None else np.asarray(s.gravity, dtype=float)
        x0, x1, y0, y1 = (float(b) for b in s.bounds)
        U = max((abs(float(side.velocity)) for side in s.sides.values()), default=0.0)
        E = self.kinetic_energy() + M * float(np.linalg.norm(g_vec)) * math.hypot(
            x1 - x0, y1 - y0) + 0.5 * M * U**2
        t_end = float(self.cfg.time.t_end)
        for axis, side in ((0, "left"), (1, "bottom")):
            if s.sides[side].kind == "periodic" and g_vec[axis]:
                E += 0.5 * M * (float(g_vec[axis]) * t_end) ** 2
        return E

    def _diagnostics(self) -> dict[str, float]:
        try:
            return {k: float(v) for k, v in
                    self.scene.diagnostics(self.state, self.setup).items()}
        except Exception:
            if self._state_finite():
                raise
            return {k: float("nan") for k in self.diag_records}  # diverged state

    def record(self, rep: StepReport | None, dt: float | None = None) -> None:
        """Append one row of the time series (all values computed before any append)."""
        v = self.state.v
        speed = np.sqrt(np.sum(v * v, axis=1))
        rep = rep or StepReport()
        vmax = float(np.max(speed)) if speed.size else 0.0
        dt_cfl = self.stepper.dt if dt is None else dt
        row: dict[str, float] = {
            "time": float(self.state.t), "max_speed": vmax,
            "kinetic_energy": self.kinetic_energy(),
            "cfl": vmax * dt_cfl / self.setup.dx, "dt": 0.0 if dt is None else float(dt)}
        for k in TIME_VARS:
            if k not in row:
                row[k] = getattr(rep, k)
        diag = self._diagnostics()
        n_before = len(self.records["time"])
        for k, val in row.items():
            self.records[k].append(val)
        for k in diag.keys() - self.diag_records.keys():  # a diagnostic appearing late
            self.diag_records[k] = [float("nan")] * n_before
        for k, lst in self.diag_records.items():
            lst.append(diag.get(k, float("nan")))
        self._record_free_surface()

    def _record_free_surface(self) -> None:
        """The rows of the removed / surface counts and the probes."""
        if self.fs_records:
            mask = getattr(self.stepper, "surface_mask", None)
            n_now = len(self.state.x)
            self.fs_records["n_removed"].append(len(self.setup0["m"]) - n_now)
            self.fs_records["n_free_surface"].append(
                int(mask.sum()) if mask is not None and len(mask) == n_now else 0)
            self.fs_records["n_particles_active"].append(n_now)
        if len(self.probes):
            self.probes.record(self.stepper, self.state)

    def remove_outflow(self) -> np.ndarray | None:
        """Remove the particles beyond an open side (they left the domain: counted in
        ``n_removed``, not a divergence); returns the mask of those kept (None: none
        removed)."""
        if not self.open_sides:
            return None
        from .free_surface import outflow, remove_particles

        gone = outflow(self.setup.bounds, self.setup.sides, self.state.x)
        gone &= np.isfinite(self.state.x).all(axis=1)  # NaN: the checks' business
        if not gone.any():
            return None
        keep = ~gone
        self.initial_fingerprint()  # of the set-up at t = 0, before it shrinks
        remove_particles(self.stepper, self.state, self.setup, keep)
        self.ids = self.ids[keep]
        return keep

    def initial_fingerprint(self) -> str:
        """sha256 of the particle set-up at t = 0 (:func:`sphlab.checkpoint.
        setup_fingerprint`), taken before the first removal shrinks the set-up; a
        checkpoint stores it and a resume compares it with a fresh build's."""
        if self._setup_fingerprint is None:
            from .checkpoint import setup_fingerprint

            self._setup_fingerprint = setup_fingerprint(self.setup)
        return self._setup_fingerprint

    def _trim_records(self) -> None:
        """After a hard stop in the middle of a record: equal lengths again."""
        n = min(len(v) for v in self.records.values())
        for lst in (*self.records.values(), *self.diag_records.values(),
                    *self.fs_records.values()):
            del lst[n:]
        self.probes.trim(n)

    def snapshot(self, flag: int = SNAP_OUTPUT) -> None:
        s = self.state
        self.snap_times.append(float(s.t))
        self.snap_flags.append(int(flag))
        snap = {"x": s.x[:, 0].copy(), "y": s.x[:, 1].copy(),
                "u": s.v[:, 0].copy(), "v": s.v[:, 1].copy(),
                "p": s.p.copy(), "phase": self.setup.phase.copy()}
        if self.free_surface.active:
            mask = getattr(self.stepper, "surface_mask", None)
            snap["free_surface"] = (mask.astype(np.int8) if mask is not None and
                                    len(mask) == len(s.x) else np.zeros(len(s.x), np.int8))
        n0 = len(self.setup0["m"])
        if len(self.ids) != n0:  # particles removed: NaN (phase, free_surface -1) there
            for k, val in snap.items():
                full = np.full(n0, -1 if k in ("phase", "free_surface") else np.nan,
                               dtype=val.dtype if k in ("phase", "free_surface") else float)
                full[self.ids] = val
                snap[k] = full
        self.snapshots.append(snap)

    def _snapshot_after_step(self, final: bool, stop: RunStatus | None) -> None:
        """Snapshots at every multiple of output_every the time crossed, at the end, and
        (flagged) at a stop, unless the stopped state has NaN/Inf: that is not data."""
        t = self.state.t
        every = self.cfg.time.output_every
        due = t >= self._next_snap * every - self.t_tol
        if due:
            self._next_snap = math.floor((t + self.t_tol) / every) + 1
        if stop is not None:
            if self._state_finite():
                self.snapshot(SNAP_STOPPED)
        elif due or (final and (not self.snap_times or self.snap_times[-1] != t)):
            self.snapshot()

    def _state_finite(self) -> bool:
        s = self.state
        return bool(np.isfinite(s.x).all() and np.isfinite(s.v).all()
                    and np.isfinite(s.p).all())

    # ---------------------------------------------------------------- watching
    def _outside_depth(self, x: np.ndarray) -> np.ndarray:
        """How far (units of dx) each particle lies outside a non-periodic side."""
        x0, x1, y0, y1 = self.setup.bounds
        sides = self.setup.sides
        depth = np.zeros(len(x))
        with np.errstate(invalid="ignore"):
            if sides["left"].kind != "periodic":
                depth = np.maximum(depth, np.maximum(x0 - x[:, 0], x[:, 0] - x1))
            if sides["bottom"].kind != "periodic":
                depth = np.maximum(depth, np.maximum(y0 - x[:, 1], x[:, 1] - y1))
        return np.nan_to_num(depth, nan=np.inf) / self.setup.dx

    def _outside_particles(self, x_prev: np.ndarray | None, v_prev: np.ndarray | None,
                           dt: float) -> list[int]:
        """The particles that left the domain: outside now, else those whose move of this
        step (x^t + dt (v^t + v^{t+1}) / 2, before the wall reflection) ended outside,
        else the largest displacements of the step."""
        s = self.state
        depth = self._outside_depth(s.x)
        if not np.any(depth > 0) and x_prev is not None and v_prev is not None \
                and x_prev is not s.x:
            depth = self._outside_depth(x_prev + 0.5 * dt * (v_prev + s.v))
        if np.any(depth > 0):
            idx = np.flatnonzero(depth > 0)
            return idx[np.argsort(-depth[idx], kind="stable")][:MAX_INVOLVED].tolist()
        if x_prev is not None and x_prev is not s.x:
            d = np.linalg.norm(s.x - x_prev, axis=1)
            return np.argsort(-d, kind="stable")[:20].tolist()
        return []

    def _density_particles(self, threshold: float) -> list[int]:
        """Particles whose summation density is off by more than ``threshold``
        (recomputed on the step's pairs only when the check fires)."""
        pairs = getattr(self.stepper, "last_pairs", None)
        if pairs is None:
            return []
        try:
            err = np.abs(op.summation_density(pairs, pairs.images.scalar(self.stepper.V),
                                              self.stepper.W0) - 1.0)
        except Exception:  # a stepper without these internals: no list, still stopped
            return []
        idx = np.flatnonzero(err > threshold)
        return idx[np.argsort(-err[idx], kind="stable")][:MAX_INVOLVED].tolist()

    def _most_energetic(self, speed: np.ndarray) -> np.ndarray:
        """The 20 particles of largest kinetic energy m v^2 / 2, largest first."""
        return np.argsort(-0.5 * self.setup.m * speed**2, kind="stable")[:20]

    def mechanical_energy(self) -> float:
        """Kinetic + potential energy, sum_i m_i (|v_i|^2 / 2 - g . x_i) (J per m depth)."""
        g = self.setup.gravity
        pe = 0.0 if g is None else -float(np.sum(self.setup.m * (self.state.x @ np.asarray(
            g, dtype=float))))
        return self.kinetic_energy() + pe

    def _energy_budget(self) -> tuple[float, float] | None:
        """(E_0, E_scale) of the mechanical-energy check, or None where the flow has an
        energy input: a moving wall or body, or a body force along a periodic side. E_0
        is the mechanical energy at t = 0 and E_scale the initial kinetic energy plus
        the potential energy above the box's lowest point along g: nothing but a
        numerical error can raise the energy of such a flow, viscosity and the
        projection only remove it."""
        s = self.setup
        if any(abs(float(side.velocity)) > 0 for side in s.sides.values()):
            return None
        if any(getattr(ob, "moving", False) for ob in s.extra.get("obstacles", ()) or ()):
            return None
        g = np.zeros(2) if s.gravity is None else np.asarray(s.gravity, dtype=float)
        for axis, side in ((0, "left"), (1, "bottom")):
            if s.sides[side].kind == "periodic" and g[axis]:
                return None
        x0, x1, y0, y1 = (float(b) for b in s.bounds)
        corners = np.array([[x0, y0], [x1, y0], [x0, y1], [x1, y1]])
        low = corners[np.argmax(corners @ g)]  # lowest point: largest g . x
        M = float(np.sum(s.m))
        scale = self.kinetic_energy() + M * float(low @ g) - float(np.sum(s.m * (s.x @ g)))
        if scale <= 0.0:
            return None
        return self.mechanical_energy(), scale

    def check(self, rep: StepReport, x_prev: np.ndarray | None = None,
              v_prev: np.ndarray | None = None) -> RunStatus | None:
        """The divergence checks of one step; a status when the run must stop.

        In order: NaN/Inf in x, v or p; particles outside the domain; CFL number;
        kinetic-energy blow-up; density error; consecutive unconverged pressure solves.
        ``x_prev``/``v_prev`` (the state before the step) name the particles that left.
        """
        c = self.cfg.checks
        s = self.state
        step, t = s.step, float(s.t)
        dt = self._last_dt
        for name, a in (("x", s.x), ("v", s.v), ("p", s.p)):
            bad = ~np.isfinite(a)
            if bad.any():
                idx = np.flatnonzero(bad.reshape(len(a), -1).any(axis=1))
                return RunStatus("diverged", f"NaN or Inf in {name} ({len(idx)} particles)",
                                 step, idx[:MAX_INVOLVED].tolist(), t)
        depth_now = float(self._outside_depth(s.x).max(initial=0.0))
        depth = max(float(rep.max_outside), depth_now)
        if depth > c.outside_tolerance:
            where = ("lie outside" if depth_now > c.outside_tolerance else
                     f"crossed a wall ({rep.n_reflected} reflected back)")
            return RunStatus("diverged", f"particles left the domain: they {where}, deepest "
                             f"{depth:.3g} dx > checks.outside_tolerance = "
                             f"{c.outside_tolerance}", step,
                             self._outside_particles(x_prev, v_prev, dt), t)
        speed = np.sqrt(np.sum(s.v**2, axis=1))
        cfl = float(speed.max()) * dt / self.setup.dx if speed.size else 0.0
        if cfl > c.cfl_max:
            idx = np.flatnonzero(speed * dt / self.setup.dx > c.cfl_max)
            idx = idx[np.argsort(-speed[idx], kind="stable")][:MAX_INVOLVED]
            return RunStatus("diverged", f"CFL number {cfl:.3g} above checks.cfl_max = "
                             f"{c.cfl_max}", step, idx.tolist(), t)
        ke = self.kinetic_energy()
        if self.energy_available > 0 and ke > c.energy_growth_max * self.energy_available:
            idx = self._most_energetic(speed)
            return RunStatus("diverged", f"kinetic energy blow-up: {ke:.3g} is "
                             f"{ke / self.energy_available:.3g} times the energy available "
                             f"({self.energy_available:.3g}) > checks.energy_growth_max = "
                             f"{c.energy_growth_max}", step, idx.tolist(), t)
        if self.energy_budget is not None:
            E0, scale = self.energy_budget
            gain = (self.mechanical_energy() - E0) / scale
            if gain > c.energy_gain_max:
                idx = self._most_energetic(speed)
                return RunStatus("diverged", f"mechanical energy gain: kinetic + potential "
                                 f"energy {gain:.3g} of the initial energy scale "
                                 f"({scale:.3g}) above its initial value, with no energy "
                                 f"input > checks.energy_gain_max = {c.energy_gain_max}",
                                 step, idx.tolist(), t)
        if rep.density_error > c.density_error_max:
            return RunStatus("diverged", f"density error {rep.density_error:.3g} above "
                             f"checks.density_error_max = {c.density_error_max}", step,
                             self._density_particles(c.density_error_max), t)
        self._unconverged = 0 if rep.solver_converged else self._unconverged + 1
        if self._unconverged >= c.solver_failures_max:
            return RunStatus("failed", f"pressure solver did not reach rtol in "
                             f"{self._unconverged} consecutive steps (last residual "
                             f"{rep.solver_residual:.3g}, info {rep.solver_info}; "
                             "checks.solver_failures_max = "
                             f"{c.solver_failures_max})", step, [], t)
        return None

    # ---------------------------------------------------------------- checkpoints
    def _checkpoint_due(self, last_wall: float) -> bool:
        ck = self.cfg.checkpoint
        if self.checkpoint_path is None:
            return False
        if ck.every_steps and self.state.step % ck.every_steps == 0:
            return True
        return bool(ck.every_minutes) and time.monotonic() - last_wall >= 60 * ck.every_minutes

    def write_checkpoint(self, path: str | Path | None = None, flush: bool = True) -> Path:
        """Write the checkpoint (atomically, keeping the previous one) and, with ``flush``,
        the run dataset so far (status ``incomplete``) when an output path is set."""
        from .checkpoint import save

        path = Path(path) if path is not None else self.checkpoint_path
        if path is None:
            raise ValueError("no checkpoint path: give one or run(output=...)")
        written = save(self, path)
        if flush and self.output_path is not None:
            from .output import write_atomic

            write_atomic(self.dataset(partial=True), self.output_path)
        return written

    def restore(self, path: str | Path) -> Path:
        """Continue from a checkpoint file (or the newest readable one of a run's
        checkpoint pair); returns the file used. Raises
        :class:`sphlab.checkpoint.CheckpointError` when none is usable or the
        configuration differs (the message names the differing keys)."""
        from .checkpoint import load_latest, restore

        data, used = load_latest(Path(path))
        restore(self, data)
        #: why newer checkpoint files were skipped (truncated, corrupt), if any
        self.restore_problems: list[str] = data["problems"]
        return used

    # ---------------------------------------------------------------- running
    def run(self, progress: bool | None = None, *, output: str | Path | None = None,
            checkpoint: str | Path | None = None) -> RunStatus:
        """Run to t_end (or until a check stops it); returns the final status.

        ``output``: the run dataset's path; the dataset is flushed there (status
        ``incomplete``) at every checkpoint and the checkpoint goes beside it
        (:func:`sphlab.checkpoint.checkpoint_path`) unless ``checkpoint`` names another
        file. Without either, nothing is written. The final dataset is the caller's to
        write (:meth:`dataset`).
        """
        from .checkpoint import checkpoint_path as _ckpt_for

        ck = self.cfg.checkpoint
        enabled = bool(ck.every_steps or ck.every_minutes)
        self.output_path = Path(output) if output is not None else None
        if checkpoint is not None:
            self.checkpoint_path = Path(checkpoint)
        elif self.output_path is not None and enabled:
            self.checkpoint_path = _ckpt_for(self.output_path)
        if not enabled:
            self.checkpoint_path = None
        if progress is None:
            progress = sys.stderr.isatty()
        t_end = float(self.cfg.time.t_end)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=t_end, initial=float(self.state.t), unit="s",
                       desc=self.cfg.scene.name, dynamic_ncols=True,
                       bar_format="{desc}: {percentage:3.0f}%|{bar}| t = {n:.4g}/{total:.4g}"
                                  " s [{elapsed}<{remaining}{postfix}]")
        if not self.records["time"]:
            self.record(None)
            self.snapshot()
            self._next_snap = 1
        self.status = RunStatus()
        t_wall = time.perf_counter()
        last_ckpt = time.monotonic()
        signals = _DeferredSignals()
        hard_stop = False  # stopped in the middle of a step: the state is not resumable
        where = "setting up"  # what the loop was doing, for a crash's reason
        try:
            with signals, self.own_global_rng():
                while True:
                    if signals.requested:
                        self.status = RunStatus(
                            "interrupted", f"interrupted by {signals.requested} at step "
                            f"{self.state.step}, t = {self.state.t:.6g} s",
                            self.state.step, [], float(self.state.t))
                        break
                    remaining = t_end - self.state.t
                    if remaining <= self.t_tol:
                        break
                    # (adaptive time stepping sets self.stepper.dt here, before the step)
                    if self.cfg.time.adaptive:
                        self.stepper.dt = self.stepper.choose_dt(
                            self.state, cfl=self.cfg.time.cfl, dt_max=self.cfg.time.dt)
                    dt_nominal = float(self.stepper.dt)
                    clipped = dt_nominal > remaining + self.t_tol
                    dt = remaining if clipped else dt_nominal  # land on t_end exactly
                    x_prev, v_prev = self.state.x, self.state.v
                    where = f"step {self.state.step + 1}"
                    if clipped:
                        self.stepper.dt = dt
                    try:
                        rep = self.stepper.step(self.state)
                    finally:
                        if clipped:
                            self.stepper.dt = dt_nominal
                    self._last_dt = dt
                    where = f"the checks and records of step {self.state.step}"
                    kept = self.remove_outflow()
                    if kept is not None:  # the state before the step, of those still here
                        x_prev, v_prev = x_prev[kept], v_prev[kept]
                    stop = self.check(rep, x_prev, v_prev)
                    final = stop is not None or t_end - self.state.t <= self.t_tol
                    if self.state.step % self.cfg.time.record_every == 0 or final:
                        self.record(rep, dt)
                    self._snapshot_after_step(final, stop)
                    if bar is not None:
                        bar.update(dt)
                        bar.set_postfix(step=self.state.step, it=rep.solver_iterations,
                                        refresh=False)
                    if stop is not None:
                        self.status = stop
                        break
                    if not final and self._checkpoint_due(last_ckpt):
                        self.wall_seconds += time.perf_counter() - t_wall
                        t_wall = time.perf_counter()
                        where = f"the checkpoint at step {self.state.step}"
                        self.write_checkpoint()
                        last_ckpt = time.monotonic()
        except KeyboardInterrupt as exc:  # a second Ctrl-C, outside the main thread, or
            # a KeyboardInterrupt subclass (the benchmark runner's time limit)
            self._trim_records()
            hard_stop = True
            how = ("Ctrl-C" if type(exc) is KeyboardInterrupt else
                   f"{type(exc).__name__}{': ' + str(exc) if str(exc) else ''}")
            self.status = RunStatus("interrupted", f"aborted by {how} in {where}",
                                    self.state.step, [], float(self.state.t))
        except Exception as exc:  # a crash is recorded, never lost
            hard_stop = True
            self._trim_records()
            self.status = RunStatus("failed", f"crashed in {where}: "
                                    f"{type(exc).__name__}: {exc}", self.state.step, [],
                                    float(self.state.t), traceback.format_exc())
        finally:
            if bar is not None:
                bar.close()
        self.wall_seconds += time.perf_counter() - t_wall
        if self.status.status == "interrupted" and self.checkpoint_path is not None \
                and not hard_stop:
            self.write_checkpoint(flush=False)  # consistent between steps; resumable
        return self.status

    def remove_checkpoints(self) -> None:
        """Delete this run's checkpoint files (a finished run does not need them)."""
        from .checkpoint import remove

        if self.checkpoint_path is not None:
            remove(self.checkpoint_path)

    def dataset(self, partial: bool = False):
        """The run dataset (see INTERFACE.md); ``partial``: a flush of a run still going
        (status ``incomplete``)."""
        from .output import run_dataset

        return run_dataset(self, partial=partial)
