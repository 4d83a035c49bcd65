"""The projection ISPH time step: the chapter's Algorithm 1.

1. x* = x^t + dt v^t                                    (predict positions)
2. v* = v^t + dt [Morris viscosity + g]                 (intermediate velocity)
3. Dirichlet wall condition on v* (ghosts; optional boundary layer)
4. L p = (div v*) / dt, L ~ div((1/rho) grad p)         (pressure Poisson equation)
5. solve (singular pure-Neumann system: p up to a constant)
6. v^{t+1} = v* - dt (1/rho) grad p                     (projection)
7. x^{t+1} = x^t + dt (v^t + v^{t+1}) / 2              (trapezoidal move)

The operators of steps 2-6 are evaluated on one set of neighbour pairs per step, built on
the predicted positions x* (``geometry: predicted``, the reason step 1 exists) or on x^t
(``geometry: current``).
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from . import correction, pairloops
from . import free_surface as _fs
from . import operators as op
from .compat import check_compatible
from .interface_density import INTERFACE_DENSITIES, segment_density
from .interfaces import Boundary, Kernel, Laplacian, SceneSetup, Solver
from .neighbours import Images, PairList, Pairs, build_pairs
from .shifting import slip_images
from .warm_start import galerkin_guess

#: BLAS threads inside a step. Every BLAS call of the step is level 1 on vectors of N
#: (the dot products of CG, the projection onto the null space): threads only add
#: synchronisation, and OpenBLAS's spinning threads make a 14k-point dot product ~200x
#: slower when the cores are shared with other processes (measured: 1.2 ms instead of
#: 5 us). Set to None to leave the BLAS threading alone.
BLAS_THREADS: int | None = 1
_controller = None


def blas_threads(limit: int | None = BLAS_THREADS):
    """Context manager limiting the BLAS thread pools (threadpoolctl) to ``limit``;
    a no-op when ``limit`` is None or threadpoolctl is not installed."""
    global _controller
    if limit is None:
        return contextlib.nullcontext()
    if _controller is None:
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:  # optional: without it the step only runs slower
            _controller = False
        else:
            _controller = ThreadpoolController()
    if _controller is False:
        return contextlib.nullcontext()
    return _controller.limit(limits=limit, user_api="blas")


@dataclass
class Numerics:
    """Discretisation choices that are not plugins (see the README for each)."""

    divergence_weight: str = "volume"  # volume: m_j/rho_j; mass: m_j (chapter's literal)
    pressure_gradient: str = "harmonic"  # harmonic | difference | symmetric
    boundary_layer: float = 0.0  # Dirichlet ramp thickness in units of dx; 0 = off
    #: eta^2 = viscosity_eta * h^2 added to |r_ij|^2 in the Morris term. 0 (the chapter's
    #: form): F_ij = (r_ij . grad W)/|r_ij|^2 stays finite as r -> 0 for every built-in
    #: kernel, and 0.01 (Morris et al. 1997) lowers the effective viscosity by ~1 %
    #: (the viscous spin-down's decay rate: -1.04 % against +0.02 % with 0)
    viscosity_eta: float = 0.0
    geometry: str = "predicted"  # predicted | current
    two_phase: str = "auto"  # auto: uniform-property fast path when possible | always
    shifting: str = "none"  # none | xu | fickian
    shifting_coefficient: float = 0.0  # 0 = method default
    #: where the shift's geometry is taken: ``step`` (the step's pairs, at x*) | ``new``
    #: (the pair list updated to x^{n+1} first, as Xu and Lind evaluate it)
    shifting_positions: str = "step"
    #: two fluids: ``tangential`` drops the shift's component along the interface normal
    #: (the colour-gradient direction), ``free`` shifts across the interface too
    shifting_interface: str = "free"
    #: the velocity of the wall images in the shift's (dr . grad) v: ``ghosts`` (the wall
    #: treatment's) | ``slip`` (the free-slip mirror; sphlab.shifting)
    shifting_wall_images: str = "ghosts"
    #: the velocity of the wall images in the PPE's divergence of v* (and the
    #: divergence_after diagnostic): ``ghosts`` (the wall treatment's) | ``slip`` (the
    #: free-slip mirror, sphlab.shifting.slip_images; the viscous term keeps the ghosts)
    divergence_wall_images: str = "ghosts"
    #: two fluids: the density of a pair across the interface in the PPE and the
    #: harmonic pressure gradient, ``mean`` (rho_i + rho_j)/2 (the chapter's) or
    #: ``segment``: integrated along the pair (sphlab.interface_density; hydrostatic
    #: rest is then discrete equilibrium at the interface too)
    interface_density: str = "mean"
    #: ``fused``: one Verlet pair list (undirected pairs, reused while particles move less
    #: than skin/2), fused sums and a fixed PPE pattern; ``reference``: the straightforward
    #: directed pairs searched every step (the same results to round-off)
    pair_path: str = "fused"
    neighbour_skin: float = 0.3  # Verlet skin in units of h (fused path); 0 = every step
    #: initial guess of the pressure solve: 0 = zero, 1 = the previous pressure, k > 1 =
    #: the Galerkin projection of the new system onto the last k pressures (Fischer 1998)
    warm_start: int = 3
    #: the fused path's pair loops: ``numba`` (compiled, one pass per operator),
    #: ``numpy``, or ``auto`` (numba when installed); the same results to round-off
    pair_backend: str = "auto"
    #: threads of the compiled loops (neighbour search, pair loops): None = the
    #: environment variable SPHLAB_THREADS, else 1; 0 = all cores
    #: (sphlab.pairloops.resolve_threads); the results do not depend on it
    threads: int | None = None
    #: kernel-gradient correction of the divergence, the pressure gradient and the
    #: shift's velocity gradients: ``none`` | ``renormalised`` (L_i = M_i^{-1},
    #: sphlab.correction)
    gradient_correction: str = "none"
    #: the viscous term: ``morris`` (the chapter's) | ``consistent`` (fatehi_manzari's
    #: Laplacian on each velocity component, sphlab.correction.consistent_viscosity)
    viscous_term: str = "morris"
    #: ``consistent_two_scale``'s inner smoothing length h_1 = viscous_inner_h h
    #: (sphlab.correction.two_scale_weights)
    viscous_inner_h: float = correction.TWO_SCALE_INNER
    #: the time integration (``time.scheme``): ``first_order`` (the chapter's projection
    #: step, first order in dt) | ``richardson`` (each step locally extrapolated from one
    #: step of dt and two of dt/2: second order, three step evaluations;
    #: :meth:`ISPHStepper.step`)
    time_scheme: str = "first_order"


#: accepted ``time.scheme`` values
TIME_SCHEMES = ("first_order", "richardson")


def composed_assembly(laplacian: Laplacian) -> bool:
    """Whether a Laplacian assembles its own matrix (overrides ``Laplacian.assemble``):
    its coefficients need more than one pair (per-particle correction tensors, a
    two-ring stencil), so the fused step hands it the directed pairs of its pair list
    instead of filling the fixed one-ring pattern from ``pair_coefficients``."""
    return type(laplacian).assemble is not Laplacian.assemble


@dataclass
class State:
    """Particle state: positions x (N,2), velocities v (N,2), pressure p (N,), time t."""

    x: np.ndarray
    v: np.ndarray
    p: np.ndarray
    t: float = 0.0
    step: int = 0


@dataclass
class StepReport:
    """What one step measured (SI-like units; seconds for timings)."""

    divergence_before: float = 0.0
    divergence_after: float = 0.0
    density_error: float = 0.0
    solver_iterations: int = 0
    solver_residual: float = 0.0
    solver_converged: bool = True
    solver_info: int = 0
    setup_seconds: float = 0.0
    solver_seconds: float = 0.0
    neighbour_seconds: float = 0.0
    operator_seconds: float = 0.0
    step_seconds: float = 0.0
    n_pairs: int = 0
    n_images: int = 0
    n_reflected: int = 0
    max_outside: float = 0.0  # deepest wall crossing this step (units of dx)
    #: particles whose gradient correction fell back to the identity (sphlab.correction)
    correction_fallback: int = 0
    extra: dict = field(default_factory=dict)


def _max_speed(v: np.ndarray) -> float:
    """max |v_i| over the particles (0 for none)."""
    v2 = np.einsum("ij,ij->i", v, v)
    return float(np.sqrt(np.max(v2))) if v2.size else 0.0


def _apply_divergence(D: tuple, v: np.ndarray) -> np.ndarray:
    """D v = D_x v^x + D_y v^y of a Laplacian's own divergence (PoissonSystem.divergence)."""
    return D[0] @ v[:, 0] + D[1] @ v[:, 1]


class ISPHStepper:
    """Advances a :class:`State` by one projection step with the chosen plugins."""

    def __init__(self, setup: SceneSetup, kernel: Kernel, laplacian: Laplacian,
                 solver: Solver, dt: float, h: float, numerics: Numerics | None = None,
                 boundary: Boundary | None = None, free_surface=None) -> None:
        self.setup = setup
        self.kernel = kernel
        self.laplacian = laplacian
        self.solver = solver
        self.dt = float(dt)
        self.dt_max = float(dt)  # the configured step: the cap of choose_dt
        self.h = float(h)
        self.num = numerics or Numerics()
        # a CG-type solver refuses an indefinite L, or the non-symmetric PPE of a wall
        # treatment that declares symmetric = False
        check_compatible(laplacian, solver, boundary)
        # constant per-particle properties: own read-only copies, so that the pair list
        # may keep what it gathers from them between neighbour searches
        self.m = np.array(setup.m, dtype=float)
        self.rho = np.array(setup.rho, dtype=float)
        self.mu = np.array(setup.mu, dtype=float)
        self.V = self.m / self.rho
        for q in (self.m, self.rho, self.mu, self.V):
            q.setflags(write=False)
        self.gravity = None if setup.gravity is None else np.asarray(setup.gravity, float)
        if self.gravity is not None and not np.any(self.gravity):
            self.gravity = None  # a scene without body force assembles none
        self.uniform = (self.num.two_phase == "auto" and np.ptp(self.rho) == 0
                        and np.ptp(self.mu) == 0)
        self.W0 = float(kernel.W(np.zeros(1), self.h)[0])
        self.r_c = kernel.radius(self.h)
        self.ones = np.ones(setup.n)
        if self.num.time_scheme not in TIME_SCHEMES:
            raise ValueError(f"time.scheme {self.num.time_scheme!r}; accepted: "
                             f"{', '.join(TIME_SCHEMES)}")
        if self.num.pair_path not in ("fused", "reference"):
            raise ValueError(f"pair_path {self.num.pair_path!r}; accepted: fused, reference")
        if self.num.viscous_term not in correction.VISCOUS_TERMS:
            raise ValueError(f"numerics.viscous_term {self.num.viscous_term!r}; accepted: "
                             f"{', '.join(correction.VISCOUS_TERMS)}")
        if self.num.viscous_term == "consistent_two_scale":
            correction.two_scale_weights(self.num.viscous_inner_h)  # 0 < s < 1
        if self.num.gradient_correction not in correction.GRADIENT_CORRECTIONS:
            raise ValueError(f"numerics.gradient_correction {self.num.gradient_correction!r}; "
                             f"accepted: {', '.join(correction.GRADIENT_CORRECTIONS)}")
        if boundary is None:
            from . import registry

            boundary = registry.create("boundaries", "hydrostatic_ghosts")
        #: the wall treatment (a ``sphlab.boundaries`` plugin)
        self.boundary: Boundary = boundary
        if setup.extra.get("obstacles") and not getattr(boundary, "curved", False):
            from . import registry

            curved = sorted(n for n, c in registry.list_plugins("boundaries").items()
                            if getattr(c, "curved", False))
            raise ValueError(
                f"boundary.name = {registry.plugin_name(boundary)!r} cannot wall the "
                f"scene's obstacles (scene.obstacles); accepted: {', '.join(curved)}")
        #: fixed wall particles (``Boundary.wall_particles``): run on the reference path
        #: (directed pairs searched every step), recorded as setup.extra['pair_path']
        self.walls = None
        if getattr(boundary, "wall_particles", False):
            self.walls = boundary.build_walls(setup, self.r_c)
            self._refuse_on_walls(laplacian)
            if self.num.pair_path != "reference":
                from dataclasses import replace

                self.num = replace(self.num, pair_path="reference")
            setup.extra["pair_path"] = "reference (wall particles)"
            self._adjoint = None  # the left null vector's solver (see _solve_walls)
            #: the fluid of each particle (distinct density and viscosity): a wall
            #: particle extrapolates from the fluid of its nearest neighbour only
            self._fluid_key = np.unique(np.column_stack([self.rho, self.mu]), axis=0,
                                        return_inverse=True)[1].ravel()
            self._y_prev: np.ndarray | None = None
        #: free-surface detection and the Dirichlet PPE (sphlab.free_surface; None: off)
        self.free_surface = free_surface if getattr(free_surface, "active", False) else None
        if self.walls is not None and any(s.kind == "open" for s in setup.sides.values()):
            raise ValueError("scene.sides: an open side is not available with boundary.name "
                             "= 'wall_particles'; accepted boundaries: the ghost plugins")
        if self.free_surface is not None and self.num.time_scheme == "richardson":
            # measured: the quick dam break gains energy and is stopped at t = 0.1 (the
            # evaluations detect different surfaces, and 2 y_2 - y_1 amplifies the jumps)
            raise ValueError("time.scheme = 'richardson' is not available with a free "
                             "surface (free_surface.detection); accepted there: "
                             "'first_order'")
        if self.free_surface is not None and self.walls is not None:
            raise ValueError("free_surface.detection: not available with boundary.name = "
                             "'wall_particles'; accepted boundaries: the ghost plugins")
        if self.num.divergence_wall_images not in ("ghosts", "slip"):
            raise ValueError(f"numerics.divergence_wall_images "
                             f"{self.num.divergence_wall_images!r}; accepted: ghosts, slip")
        if self.num.divergence_wall_images == "slip" and (
                self.walls is not None or getattr(laplacian, "own_gradient", False)):
            raise ValueError("numerics.divergence_wall_images = 'slip' is not available "
                             "with wall particles or a Laplacian with its own divergence; "
                             "accepted there: 'ghosts'")
        if self.walls is None:  # the left null vector of a non-symmetric Laplacian's PPE
            self._adjoint, self._y_prev = None, None
        if self.num.interface_density not in INTERFACE_DENSITIES:
            raise ValueError(f"numerics.interface_density = {self.num.interface_density!r}; "
                             f"accepted: {', '.join(INTERFACE_DENSITIES)}")
        #: the pairs' density across the interface is integrated along them
        self._segment = self.num.interface_density == "segment" and not self.uniform
        if self._segment:
            from . import registry

            if not getattr(laplacian, "interface_density", False):
                ok = sorted(n for n, c in registry.list_plugins("laplacians").items()
                            if getattr(c, "interface_density", False))
                raise ValueError(
                    f"numerics.interface_density = 'segment' needs a Laplacian that reads "
                    f"the pair density; laplacian.name = {registry.plugin_name(laplacian)!r} "
                    f"does not; accepted: {', '.join(ok)}")
            if self.num.pressure_gradient != "harmonic":
                raise ValueError(
                    "numerics.interface_density = 'segment' weighs the harmonic pressure "
                    f"gradient; numerics.pressure_gradient = {self.num.pressure_gradient!r}; "
                    "accepted: harmonic")
        # a Laplacian composed from the stepper's own operators reads its choices
        getattr(laplacian, "bind_numerics", lambda num: None)(self.num)
        if getattr(laplacian, "own_gradient", False):
            self._refuse_own_gradient(laplacian)
        self.plist = PairList(setup.bounds, setup.sides, kernel, self.h,
                              skin=self.num.neighbour_skin * self.h,
                              boundary=boundary, backend=self.num.pair_backend)
        self.plist.set_constants(self.m, self.rho, self.mu, self.V)
        #: the compiled loops' thread count, set at every step (numerics.threads)
        self.threads = pairloops.resolve_threads(self.num.threads)
        pairloops.set_threads(self.threads)  # (a scene's set-up may search already)
        self._last_pairs: Pairs | None = None
        self._last_from_plist = False
        self._t_geom = 0.0  # the time of the last step's geometry (wall positions)

    def _refuse_own_gradient(self, laplacian: Laplacian) -> None:
        """A Laplacian that brings the corrector's gradient (the exact projection's
        adjoint, ``PoissonSystem.gradient``) has no image pressure offsets and no
        Dirichlet rows: refuse the hydrostatic walls (with gravity) and free surfaces."""
        from . import registry

        name = registry.plugin_name(laplacian)
        walls = sorted(k for k, side in self.setup.sides.items() if side.kind != "periodic")
        if getattr(laplacian, "periodic_only", False) and walls:
            raise ValueError(f"scene.sides: {', '.join(walls)} not periodic; laplacian.name = "
                             f"{name!r} takes periodic sides only; accepted: scene.sides "
                             "all periodic, or another Laplacian")
        if self.gravity is not None and getattr(self.boundary, "gravity_consistent", False):
            raise ValueError(
                f"boundary.name = {registry.plugin_name(self.boundary)!r} (image pressure "
                f"p_src + rho g.d) is not available with laplacian.name = {name!r}, whose "
                "corrector applies the gradient adjoint to the divergence (no image "
                "pressure offsets) in a scene with gravity; accepted: boundary: {name: "
                "mirror_ghosts, pressure: neumann}, or a one-ring Laplacian")
        if self.free_surface is not None:
            raise ValueError(
                f"free_surface.detection is not available with laplacian.name = {name!r} "
                "(its adjoint gradient has no Dirichlet surface rows); accepted: "
                "free_surface.detection = 'none', or a one-ring Laplacian")

    def _refuse_on_walls(self, laplacian: Laplacian) -> None:
        """The wall-particle step (:meth:`_step_walls`) has neither the gradient
        correction, the consistent viscous term, the segment interface density (two
        fluids) nor a composed (two-ring) PPE operator: refuse them rather than run
        without them."""
        options = [("gradient_correction", self.num.gradient_correction, "none"),
                   ("viscous_term", self.num.viscous_term, "morris")]
        if not self.uniform:
            options.append(("interface_density", self.num.interface_density, "mean"))
        for key, value, only in options:
            if value != only:
                raise ValueError(f"numerics.{key} = {value!r} is not available with "
                                 f"boundary.name = 'wall_particles'; accepted there: "
                                 f"{only!r} (or a ghost boundary)")
        if getattr(laplacian, "stencil_rings", 1) > 1:
            raise ValueError(f"laplacian.name = {type(laplacian).__name__!r} (a two-ring "
                             "operator) is not available with boundary.name = "
                             "'wall_particles'; accepted there: the one-ring Laplacians")

    @property
    def last_pairs(self) -> Pairs | None:
        """The directed pairs of the last step (geometry of its operators)."""
        if self._last_from_plist:
            self._last_pairs = self.plist.directed()
            self._last_from_plist = False
        return self._last_pairs

    @last_pairs.setter
    def last_pairs(self, pairs: Pairs | None) -> None:
        self._last_pairs = pairs
        self._last_from_plist = False

    # ------------------------------------------------------------------ time step
    def shift_limit(self) -> float | None:
        """The largest sigma = A max|v| dt / h (:meth:`shift_number`) at which the
        Fickian shift is linearly stable on a lattice
        (:func:`sphlab.shifting.fickian_sigma_limit`; 0.54 for the cubic spline at h/dx
        1.3). Above it the shift grows particle-scale modes, reaches its 0.2 dx cap and
        its first-order velocity correction feeds energy into the flow
        (docs/operators.md, session 10). None without Fickian shifting."""
        if self.num.shifting != "fickian":
            return None
        from .shifting import fickian_sigma_limit

        return fickian_sigma_limit(self.kernel, self.h / self.setup.dx)

    def shift_number(self, speed, dt):
        """The Fickian shift's diffusion number sigma = A speed dt / h (A the shifting
        coefficient, 2 by default; element-wise for arrays of speeds and steps)."""
        return (self.num.shifting_coefficient or 2.0) * speed * dt / self.h

    def shift_sigma(self, v: np.ndarray, dt: float | None = None
                    ) -> tuple[float, float] | None:
        """(sigma, limit) of the Fickian shift at velocities v and step dt (default the
        stepper's): :meth:`shift_number` at max|v|, :meth:`shift_limit`. None without
        Fickian shifting."""
        limit = self.shift_limit()
        if limit is None:
            return None
        return float(self.shift_number(_max_speed(v), self.dt if dt is None else dt)), limit

    def choose_dt(self, state: State, cfl: float = 0.25, dt_max: float | None = None
                  ) -> float:
        """The largest stable step for ``state`` (s), the smallest of
        cfl h / max|v| (advection), 0.125 h^2 / max(mu/rho) (explicit viscosity) and
        0.25 sqrt(h / |g|) (body force), the limits of Morris et al. (1997) with the
        advective sound speed replaced by the flow speed (incompressible SPH), with
        Fickian shifting sigma_max h / (A max|v|) (the shift's stability limit,
        :meth:`shift_limit`; with the default A = 2 and the cubic spline it is above the
        advective one), and the cap ``dt_max`` (default: the configured dt)."""
        limits = [self.dt_max if dt_max is None else float(dt_max)]
        v_max = _max_speed(state.v)
        if v_max > 0:
            limits.append(cfl * self.h / v_max)
            shift = self.shift_limit()
            if shift is not None:  # sigma = limit at dt = limit / sigma(dt = 1 s)
                limits.append(shift / self.shift_number(v_max, 1.0))
        nu_max = float(np.max(self.mu / self.rho)) if self.mu.size else 0.0
        if nu_max > 0:
            limits.append(0.125 * self.h**2 / nu_max * self.viscous_dt_factor())
        if self.gravity is not None:
            limits.append(0.25 * np.sqrt(self.h / float(np.linalg.norm(self.gravity))))
        return float(min(limits))

    def viscous_dt_factor(self) -> float:
        """Factor on the explicit viscous limit: 1, or the two-scale term's
        (:func:`sphlab.correction.two_scale_dt_factor`)."""
        if self.num.viscous_term == "consistent_two_scale":
            return correction.two_scale_dt_factor(self.num.viscous_inner_h)
        return 1.0

    # ------------------------------------------------------------------ pieces
    def images(self, x: np.ndarray) -> Images:
        return self.boundary.images(x, self.setup.bounds, self.setup.sides, self.r_c)

    def pairs(self, x: np.ndarray, t: float | None = None) -> Pairs:
        """Neighbour pairs (with images, or the wall particles at time t: default the
        time of the last step's geometry) at positions x."""
        if self.walls is not None:
            return self.wall_pairs(x, self._t_geom if t is None else t)
        return build_pairs(self.images(x), self.kernel, self.h)

    def wall_pairs(self, x: np.ndarray, t: float) -> Pairs:
        """Directed pairs of the fluid at x with the fluid and the wall particles at
        time t (their :class:`WallImages` as ``images``)."""
        im, (i, j) = self.boundary.cloud(self.walls, x, t, self.kernel, self.h,
                                         self.setup.bounds, self.setup.sides,
                                         fluid_key=self._fluid_key)
        r_ij = im.x[i] - im.x[j]
        r = np.sqrt(np.einsum("ij,ij->i", r_ij, r_ij))
        W, dW = self.kernel.W_and_dW_dr(r, self.h)
        F = np.divide(dW, r, out=np.zeros_like(r), where=r > 0)
        return Pairs(i=i, j=j, r_ij=r_ij, r=r, W=np.asarray(W, float),
                     grad_W=r_ij * F[:, None], F=F, h=self.h, images=im,
                     kernel=self.kernel)

    def _all(self, pairs: Pairs, q: np.ndarray) -> np.ndarray:
        return pairs.images.scalar(q)

    def viscous_acceleration(self, pairs: Pairs, v: np.ndarray) -> np.ndarray:
        """Morris viscous term (length/time^2); ``numerics.viscous_term: consistent``:
        the consistent Laplacian's (sphlab.correction.consistent_viscosity)."""
        v_all = pairs.images.velocity(v)
        if self.num.viscous_term == "consistent":
            return correction.consistent_viscosity(pairs, v_all, self._all(pairs, self.m),
                                                   self._all(pairs, self.rho),
                                                   self._all(pairs, self.mu),
                                                   backend=self.num.pair_backend)
        if self.num.viscous_term == "consistent_two_scale":
            return correction.two_scale_viscosity(pairs, v_all, self._all(pairs, self.m),
                                                  self._all(pairs, self.rho),
                                                  self._all(pairs, self.mu),
                                                  s=self.num.viscous_inner_h,
                                                  backend=self.num.pair_backend)
        eta2 = self.num.viscosity_eta * self.h**2
        if self.uniform:
            # one fluid: m_j (mu_i + mu_j)/(rho_i rho_j) = 2 mu m / rho^2, a scalar
            r2 = pairs.r**2
            c = ((2.0 * self.mu[0] * self.m[0] / self.rho[0] ** 2) * pairs.F * r2
                 / op.r2_eta(r2, eta2))
            return pairs.sum_i(c[:, None] * (v_all[pairs.i] - v_all[pairs.j]))
        return op.morris_viscosity(pairs, v_all, self._all(pairs, self.m),
                                   self._all(pairs, self.rho), self._all(pairs, self.mu),
                                   eta2)

    def divergence(self, pairs: Pairs, v: np.ndarray, dv_body: np.ndarray | None = None,
                   L: np.ndarray | None = None) -> np.ndarray:
        """SPH difference divergence of a fluid velocity field (1/time); ``dv_body``: the
        body-force increment dt g of an intermediate velocity (see
        :meth:`sphlab.neighbours.Images.velocity`); ``L``: the gradient correction
        (sphlab.correction), L_i : (grad v)_i."""
        w = self.V if self.num.divergence_weight == "volume" else self.m
        im = pairs.images
        if self.num.divergence_wall_images == "slip":
            im = slip_images(im)
        v_all = im.velocity(v, dv_body)
        w_all = self._all(pairs, w)
        if L is None:
            return op.divergence(pairs, v_all, w_all)
        T = np.stack([op.gradient(pairs, v_all[:, c], w_all) for c in range(2)], axis=1)
        return correction.contract(L, T)

    def gradient_correction(self, pairs: Pairs | None = None
                            ) -> tuple[np.ndarray | None, np.ndarray | None, int]:
        """(L for gradients, L for the divergence, fallback count) of the step's geometry
        (directed ``pairs``, or the fused path's pair list when None); (None, None, 0)
        without ``numerics.gradient_correction``. The divergence's L is built from its
        own weights (m_j with ``divergence_weight: mass``)."""
        if self.num.gradient_correction == "none":
            return None, None, 0
        mass = self.num.divergence_weight == "mass"
        if pairs is None:
            L, n_fb = correction.correction_pairs(self.plist, self.V, self.uniform)
            L_div = correction.correction_pairs(self.plist, self.m, self.uniform)[0] \
                if mass else L
        else:
            L, n_fb = correction.correction(pairs, self._all(pairs, self.V))
            L_div = correction.correction(pairs, self._all(pairs, self.m))[0] if mass else L
        return L, L_div, n_fb

    def pressure_acceleration(self, pairs: Pairs, p: np.ndarray,
                              offset: np.ndarray | None = None,
                              L: np.ndarray | None = None) -> np.ndarray:
        """(1/rho) grad p (length/time^2), images carrying their source's pressure plus
        ``offset`` (per point, zero on the fluid; None: no offsets); ``L``: the gradient
        correction (sphlab.correction), applied to the sum."""
        p_all = self._all(pairs, p)
        if offset is not None:
            p_all = p_all + offset
        if self.num.pressure_gradient == "symmetric":
            acc = op.gradient_symmetric(pairs, p_all, self._all(pairs, self.m),
                                        self._all(pairs, self.rho))
        elif self.num.pressure_gradient == "harmonic" and not self.uniform:
            acc = op.gradient_harmonic(pairs, p_all, self._all(pairs, self.V),
                                       self._all(pairs, self.rho))
        else:
            acc = op.gradient(pairs, p_all, self._all(pairs, self.V)) / self.rho[:, None]
        return acc if L is None else correction.apply(L, acc)

    def boundary_layer(self, x: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The chapter's Dirichlet "boundary layer": inside a layer of thickness
        delta = boundary_layer * dx next to a no-slip wall the velocity ramps linearly from
        the wall velocity to the free-stream value (METHOD.md step 3; the ramp shape is
        the chapter's open point, linear is used)."""
        delta = self.num.boundary_layer * self.setup.dx
        if delta <= 0:
            return v
        x0, x1, y0, y1 = self.setup.bounds
        v = v.copy()
        for name, d, t_axis in (("left", x[:, 0] - x0, 1), ("right", x1 - x[:, 0], 1),
                                ("bottom", x[:, 1] - y0, 0), ("top", y1 - x[:, 1], 0)):
            side = self.setup.sides[name]
            if side.kind != "no_slip":
                continue
            s = np.clip(d / delta, 0.0, 1.0)[:, None]
            wall = np.zeros(2)
            wall[t_axis] = side.velocity
            v = wall + s * (v - wall)
        return v

    def reflect_into_box(self, x: np.ndarray, v: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray | None, int, float]:
        """Mirror particles that crossed a wall back inside (periodic sides wrap) and
        reverse their velocity normal to that wall (an elastic bounce: a mirrored
        particle keeping its velocity into the wall would cross again); returns
        (x, v, how many crossed, the deepest crossing in units of dx)."""
        x0, x1, y0, y1 = self.setup.bounds
        x = x.copy()
        if v is not None:
            v = v.copy()
        count = 0
        depth = 0.0
        for axis, lo, hi, s_lo, _s_hi in ((0, x0, x1, "left", "right"),
                                         (1, y0, y1, "bottom", "top")):
            c = x[:, axis]
            if self.setup.sides[s_lo].kind == "periodic":
                x[:, axis] = lo + np.mod(c - lo, hi - lo)
                continue
            below, above = c < lo, c > hi
            if self.setup.sides[s_lo].kind == "open":  # leaves: removed by the simulation
                below[:] = False
            if self.setup.sides[_s_hi].kind == "open":
                above[:] = False
            count += int(below.sum() + above.sum())
            if count:
                depth = max(depth, float(np.max(lo - c, initial=0.0)),
                            float(np.max(c - hi, initial=0.0)))
            c[below] = 2 * lo - c[below]
            c[above] = 2 * hi - c[above]
            if v is not None:
                crossed = below | above
                v[crossed, axis] = -v[crossed, axis]
        return x, v, count, depth / self.setup.dx

    # ------------------------------------------------------------------ the step
    def step(self, state: State) -> StepReport:
        """Advance ``state`` in place by dt; returns what the step measured."""
        pairloops.set_threads(self.threads)
        with blas_threads(BLAS_THREADS):
            if self.num.time_scheme == "richardson":
                return self._step_richardson(state)
            return self._step_once(state)

    def _step_once(self, state: State) -> StepReport:
        """One projection step of dt (the chapter's scheme, first order in time)."""
        if self.walls is not None:
            return self._step_walls(state)
        if self.num.pair_path == "reference":
            return self._step_reference(state)
        return self._step_fused(state)

    def _step_richardson(self, state: State) -> StepReport:
        """A locally extrapolated step (``time.scheme: richardson``): from (x^n, v^n) one
        projection step of dt gives (x_1, v_1), two steps of dt/2 give (x_2, v_2), and

            x^{n+1} = 2 x_2 - x_1,   v^{n+1} = 2 v_2 - v_1,   p^{n+1} = p_2,

        which cancels the first-order step's leading local error O(dt^2): the step is
        second order in dt (global error O(dt^2)) for three step evaluations. The
        differences x_2 - x_1 are taken across periodic sides (nearest image) and the
        extrapolated positions wrapped and reflected into the box like any step's.
        The report is the last half step's, with the three evaluations' solver
        iterations, timings and reflections summed (a search in any of them counts)."""
        t_start = time.perf_counter()
        dt = float(self.dt)
        t0, step0 = state.t, state.step
        # the warm start (initial_guess) keeps two histories: the full steps' pressures
        # and the half steps' (a step's pressure holds a part that scales as 1/dt: the
        # divergence its projection leaves, so the two kinds differ; mixed, they cost
        # ~1.5x the iterations). It recognises a history by the identity of its newest
        # pressure, so the full step starts from the last full step's pressure itself.
        hist = list(getattr(self, "_p_hist", []))
        hist_full = getattr(self, "_p_hist_full", [])
        if hist_full and len(hist_full[0]) == len(state.p):
            self._p_hist, p_full = hist_full, hist_full[0]
        else:
            p_full = state.p
        full = State(x=state.x.copy(), v=state.v.copy(), p=p_full, t=t0, step=step0)
        reports = [self._step_once(full)]
        self._p_hist_full = getattr(self, "_p_hist", []) if self.num.warm_start > 1 \
            else [full.p]
        self._p_hist = hist
        self.dt = 0.5 * dt
        try:
            reports.append(self._step_once(state))
            reports.append(self._step_once(state))
        finally:
            self.dt = dt
        rep = reports[-1]
        # 2 x_2 - x_1, wrapped across periodic sides and mirrored off walls
        x_new, v_new, n_ref, depth = self.reflect_into_box(
            self.extrapolate_positions(full.x, state.x), 2.0 * state.v - full.v)
        if self.walls is not None:
            x_new, v_new, n_in = self.walls.push_out(x_new, v_new, t0 + dt)
            n_ref += n_in
        state.x, state.v = x_new, v_new
        state.t, state.step = t0 + dt, step0 + 1
        for k in ("solver_iterations", "setup_seconds", "solver_seconds",
                  "neighbour_seconds", "operator_seconds", "n_reflected"):
            setattr(rep, k, sum(getattr(r, k) for r in reports))
        rep.n_reflected += n_ref
        rep.max_outside = max(depth, *(r.max_outside for r in reports))
        rep.solver_converged = all(r.solver_converged for r in reports)
        rep.solver_info = next((r.solver_info for r in reports if r.solver_info), 0)
        rep.solver_residual = max(r.solver_residual for r in reports)
        searches = [r.extra.get("neighbour_search") for r in reports]
        if all(isinstance(s, bool) for s in searches):
            rep.extra["neighbour_search"] = any(searches)
        rep.extra["richardson_evaluations"] = 3
        rep.step_seconds = time.perf_counter() - t_start
        return rep

    def extrapolate_positions(self, x_1: np.ndarray, x_2: np.ndarray) -> np.ndarray:
        """2 x_2 - x_1 with x_2 - x_1 the nearest image across periodic sides (one of the
        two may have wrapped and the other not); not yet wrapped into the box."""
        d = x_2 - x_1
        x0, x1, y0, y1 = self.setup.bounds
        for axis, size, side in ((0, x1 - x0, "left"), (1, y1 - y0, "bottom")):
            if self.setup.sides[side].kind == "periodic":
                d[:, axis] -= np.round(d[:, axis] / size) * size
        return x_2 + d

    def initial_guess(self, K, f: np.ndarray, p_prev: np.ndarray | None
                      ) -> np.ndarray | None:
        """Initial guess of the pressure solve (see ``Numerics.warm_start``).

        With k > 1 previous pressures Z (constant removed), x0 = Z y with
        (Z^T K Z) y = Z^T f: the best combination of the recent pressures in the energy
        norm of the new system (K changes every step, so Z^T K Z is formed anew: k
        sparse products). Nearly dependent columns are cut by a pseudo-inverse.
        """
        k = int(self.num.warm_start)
        if p_prev is None or len(p_prev) != len(f) or k <= 0:
            self._p_hist = []
            return None
        hist = getattr(self, "_p_hist", [])
        if not hist or hist[0] is not p_prev:
            hist = [p_prev]
        self._p_hist = hist = hist[:max(k, 1)]
        if k == 1 or len(hist) < 2:
            return p_prev
        Z = np.column_stack(hist)
        Z -= Z.mean(axis=0)
        x0 = galerkin_guess(K, f, Z)
        return p_prev if x0 is None else x0

    def _solve(self, K, f, state: State, rep: StepReport,
               diag: np.ndarray | None = None) -> np.ndarray:
        """Step 5: :meth:`_solve_neumann`; a Laplacian that declares ``symmetric = False``
        (its left null vector is not the constant) through the row scaling of
        :meth:`_solve_walls`."""
        if not getattr(self.laplacian, "symmetric", True) and self.walls is None:
            return self._solve_walls(K, f, state, rep)
        if getattr(self.laplacian, "pressure_level", "solved") == "free":
            return self._solve_level_free(K, f, state, rep)
        return self._solve_neumann(K, f, state, rep, diag)

    def _solve_level_free(self, K, f, state: State, rep: StepReport) -> np.ndarray:
        """Step 5 for an exact projection whose gradient must not see the pressure's level
        (``pressure_level: free``): with s the row weights, the pressure q with s.q = 0
        and K q = f + beta s (the projection onto the velocities whose divergence is
        uniform; the uniform part, the difference divergence's non-conservation, stays),
        from two solves with the non-singular K: q = K^-1 f - (s.K^-1 f / s.K^-1 s) K^-1 s
        (the second warm-started from the last step's)."""
        s = np.asarray(self.laplacian.row_weights(self.m, self.rho), dtype=float)
        x0 = self.initial_guess(K, f, state.p)
        a, info = self.solver.solve(K, f, x0=x0)
        y_prev = getattr(self, "_y_level", None)
        b, info_b = self.solver.solve(K, s, x0=y_prev if y_prev is not None
                                      and len(y_prev) == len(s) else None)
        self._y_level = b
        q = a - (s @ a) / (s @ b) * b
        r = K @ q - f
        r -= (s @ r) / (s @ s) * s
        if self.num.warm_start > 1:
            self._p_hist = [q, *getattr(self, "_p_hist", [])][:self.num.warm_start]
        rep.setup_seconds = info.setup_seconds + info_b.setup_seconds
        rep.solver_seconds = info.solve_seconds + info_b.solve_seconds
        rep.solver_iterations = info.iterations + info_b.iterations
        # converged: the combination's residual (K^-1 s alone, along K's near-null
        # level, may stay above rtol near a lattice without harm)
        rep.solver_residual = float(np.linalg.norm(r) / (np.linalg.norm(f) or 1.0))
        rep.solver_converged = rep.solver_residual <= self.solver.rtol
        rep.solver_info = 0 if rep.solver_converged else (info.info or info_b.info or 1)
        return q

    def _solve_neumann(self, K, f, state: State, rep: StepReport,
                       diag: np.ndarray | None = None) -> np.ndarray:
        """Step 5: the pure-Neumann PPE, warm-started from the recent pressures.

        A particle without neighbours has an empty row and column in K, a second null
        vector that makes the projected system inconsistent: it gets p = 0 (row
        K_ii = max diag K, f_i = 0) and the null space is the constant on the others.
        A Laplacian that declares ``neumann = False`` (constants not in its null space:
        the exact projection) is solved without a null space."""
        neumann = getattr(self.laplacian, "neumann", True)
        null = self.ones
        lone = np.flatnonzero((K.diagonal() if diag is None else diag) == 0)
        if lone.size:
            lone = lone[np.asarray(abs(K[lone]).sum(axis=1)).ravel() == 0]
        if lone.size:
            d = float(K.diagonal().max()) or 1.0
            K = (K + sp.csr_matrix((np.full(lone.size, d), (lone, lone)), shape=K.shape)).tocsr()
            f = f.copy()
            f[lone] = 0.0
            null = self.ones.copy()
            null[lone] = 0.0
        if not neumann:
            null = np.zeros(0)
        x0 = self.initial_guess(K, f, state.p)
        p, info = self.solver.solve(K, f, x0=x0, nullspace=null if null.any() else None)
        setup_s, solve_s, its = info.setup_seconds, info.solve_seconds, info.iterations
        if not info.converged and neumann:
            # a group of particles detached from the rest (a gap wider than the kernel
            # support opened) is a further null vector, and the system projected onto
            # the constant alone is inconsistent: pin every component but the largest
            # (p = 0 there: no pressure force on a detached group) and solve again
            pinned = self._detached(K)
            if pinned.size:
                d = float(K.diagonal().max()) or 1.0
                K = (K + sp.csr_matrix((np.full(pinned.size, d), (pinned, pinned)),
                                       shape=K.shape)).tocsr()
                f = f.copy()
                f[pinned] = 0.0
                null = null.copy()
                null[pinned] = 0.0
                p, info = self.solver.solve(K, f, x0=None,
                                            nullspace=null if null.any() else None)
                setup_s += info.setup_seconds
                solve_s += info.solve_seconds
                its += info.iterations
                rep.extra["detached_particles"] = int(pinned.size)
        if self.num.warm_start > 1:
            self._p_hist = [p, *self._p_hist][:self.num.warm_start]
        rep.setup_seconds, rep.solver_seconds = setup_s, solve_s
        rep.solver_iterations, rep.solver_residual = its, info.residual
        rep.solver_converged, rep.solver_info = info.converged, info.info
        return p

    @staticmethod
    def _detached(K) -> np.ndarray:
        """Rows of K outside its largest connected component (the neighbour graph of the
        PPE; lone particles, already pinned, are among them: pinning again is harmless)."""
        from scipy.sparse.csgraph import connected_components

        n_comp, label = connected_components(K, directed=False)
        if n_comp <= 1:
            return np.empty(0, dtype=np.intp)
        main = int(np.argmax(np.bincount(label)))
        return np.flatnonzero(label != main)

    def _step_fused(self, state: State) -> StepReport:
        """Algorithm 1 on the Verlet pair list: each undirected pair is evaluated once
        per step, its contributions summed to both ends by sparse incidence products,
        and the PPE filled into the pair list's fixed CSR pattern."""
        t_start = time.perf_counter()
        rep = StepReport()
        dt = self.dt
        x_n, v_n = state.x, state.v
        pl = self.plist
        uni = self.uniform

        # 1. predict positions
        x_star = x_n + dt * v_n
        x_geom = x_star if self.num.geometry == "predicted" else x_n
        t0 = time.perf_counter()
        rep.extra["neighbour_search"] = pl.update(x_geom)
        rep.neighbour_seconds = time.perf_counter() - t0
        rep.n_pairs, rep.n_images = pl.counts()
        # images' pressure offsets (walls consistent with the body force), None: p_src
        c_img = self.boundary.pressure_offset(pl.images, x_geom, self.rho, self.gravity)

        t0 = time.perf_counter()
        # 2. intermediate velocity: viscosity (+ body force when the scene has one)
        if np.any(self.mu):
            eta2 = self.num.viscosity_eta * self.h**2
            if self.num.viscous_term == "consistent":
                a = correction.consistent_viscosity_pairs(pl, v_n, self.m, self.rho, self.mu,
                                                          backend=self.num.pair_backend)
            elif self.num.viscous_term == "consistent_two_scale":
                a = correction.two_scale_viscosity_pairs(pl, v_n, self.m, self.rho, self.mu,
                                                         s=self.num.viscous_inner_h,
                                                         backend=self.num.pair_backend)
            else:
                a = op.morris_viscosity_pairs(pl, op.velocity_components(pl, v_n), self.m,
                                              self.rho, self.mu, eta2, uniform=uni)
            v_star = v_n + dt * a
            del a
        else:
            v_star = v_n.copy()
        if self.gravity is not None:
            v_star += dt * self.gravity
        # 3. Dirichlet wall condition (ghosts carry the wall velocity; optional layer)
        v_star = self.boundary_layer(x_star, v_star)
        del x_star, x_geom  # the pair list has its geometry (memory for the solve)
        # 4. pressure Poisson equation  L p = div(v*) / dt
        w_div = self.V if self.num.divergence_weight == "volume" else self.m
        dv_body = None if c_img is None else dt * self.gravity
        L, L_div, rep.correction_fallback = self.gradient_correction()
        div_star = self._divergence_fused(self._divergence_velocity(v_star, dv_body), w_div,
                                          L_div)
        pl.rho_pair = (segment_density(pl.a, pl.src_b, np.where(pl.inside, pl.r, np.inf),
                                       self.rho, self.setup.dx, n_both=pl.n_ff)
                       if self._segment else None)
        G_ppe = D_ppe = None  # the corrector's gradient (and divergence), when given
        if composed_assembly(self.laplacian):  # a per-particle / two-ring operator
            K, w, l_img, G_ppe = self._assemble_directed(c_img)
            K_diag = K.diagonal()
            D_ppe = self._ppe_divergence
            if D_ppe is not None:  # an exact projection on a divergence of its own
                div_star = _apply_divergence(D_ppe, v_star)
        else:
            K, w = op.assemble_ppe(pl, self.laplacian, self.m, self.rho,
                                   symmetric_pairs=uni and self.laplacian.symmetric)
            # the fixed pattern's diagonal slots; a compact list's K has its own pattern
            K_diag = K.diagonal() if pl.compact else K.data[pl.slot_diag]
            l_img = None if c_img is None else op.ppe_image_source(
                pl, self.laplacian, self.m, self.rho, c_img)
        f = -w * div_star / dt
        if l_img is not None:  # L p + l = div(v*)/dt: the offsets go to the right side
            f += w * l_img
        rep.divergence_before = op.rms(div_star)
        del div_star, l_img
        rep.operator_seconds = time.perf_counter() - t0

        # 5. solve (pure Neumann: the constant is the null space; with a free surface
        # p = p_ambient on the surface particles, sphlab.free_surface)
        surface = None if self.free_surface is None else _fs.detect(self, plist=pl)
        p = (self._solve(K, f, state, rep, diag=K_diag) if surface is None
             else _fs.solve_dirichlet(self, K, f, surface, state, rep))

        t0 = time.perf_counter()
        # 6. projection
        p_img = None if c_img is None else p[pl.images.src[len(p):]] + c_img
        if G_ppe is not None:  # the exact projection's adjoint gradient (correction in it)
            acc_p = np.column_stack([G_a @ p for G_a in G_ppe])
        elif self.num.pressure_gradient == "symmetric":
            acc_p = op.gradient_symmetric_pairs(pl, p, self.m, self.rho, p_images=p_img)
        elif self.num.pressure_gradient == "harmonic" and not uni:
            c_ab = (1.0 / pl.rho_pair if pl.rho_pair is not None else pl.cached(
                "harmonic", lambda: 2.0 / (pl.at_a(self.rho) + pl.at_b(self.rho)), self.rho))
            acc_p = op.gradient_pairs(pl, p, self.V, pair_weight=c_ab, q_images=p_img)
        else:
            acc_p = op.gradient_pairs(pl, p, self.V, uniform=uni,
                                      q_images=p_img) / self.rho[:, None]
        if L is not None and G_ppe is None:
            acc_p = correction.apply(L, acc_p)
        if surface is not None:  # the surface's cut supports (sphlab.free_surface)
            acc_p = _fs.correct_gradient(self, acc_p)
        v_new = v_star - dt * acc_p
        # 7. trapezoidal move
        x_new = x_n + 0.5 * dt * (v_n + v_new)
        x_new, v_new, rep.n_reflected, rep.max_outside = self.reflect_into_box(x_new, v_new)

        # diagnostics on the same pairs (the divergence before: above)
        rep.divergence_after = op.rms(self._divergence_fused(
            self._divergence_velocity(v_new), w_div, L_div) if D_ppe is None
            else _apply_divergence(D_ppe, v_new))
        # phase-aware: rho_i sum_j V_j W_ij / rho_i - 1 (= rho_summation/rho_0 - 1 in one fluid)
        vol_sum = op.summation_density_pairs(pl, self.V, self.W0, uniform=uni)
        rep.density_error = float(np.max(np.abs(vol_sum - 1.0)))
        rep.operator_seconds += time.perf_counter() - t0

        self._last_from_plist = True
        return self._finish(state, rep, x_new, v_new, p, dt, t_start)

    def _divergence_velocity(self, v: np.ndarray, dv_body: np.ndarray | None = None
                             ) -> tuple[np.ndarray, np.ndarray]:
        """Velocity components of every point in the PPE's divergence on the pair list:
        the wall treatment's images, or their free-slip mirror with
        ``numerics.divergence_wall_images: slip``."""
        pl = self.plist
        if self.num.divergence_wall_images == "slip":
            from types import SimpleNamespace

            pl = SimpleNamespace(images=slip_images(pl.images), backend=pl.backend)
        return op.velocity_components(pl, v, dv_body)

    def _divergence_fused(self, v_xy: tuple[np.ndarray, np.ndarray], w: np.ndarray,
                          L: np.ndarray | None) -> np.ndarray:
        """The divergence on the pair list, corrected (L_i : (grad v)_i) when L is given."""
        pl, uni = self.plist, self.uniform
        if L is None:
            return op.divergence_pairs(pl, v_xy, w, uniform=uni)
        T = np.stack([op.gradient_of_points(pl, vc, w, uniform=uni) for vc in v_xy], axis=1)
        return correction.contract(L, T)

    def _assemble_directed(self, c_img: np.ndarray | None) -> tuple[
            sp.csr_matrix, np.ndarray, np.ndarray | None, tuple | None]:
        """K = -diag(w) L of a Laplacian that assembles its own matrix (per-particle or
        wider stencils, :func:`composed_assembly`) from the directed pairs of the pair
        list, the images' pressure-offset source l (None without offsets) and the
        corrector's gradient when the Laplacian gives one (``PoissonSystem.gradient``)."""
        pairs = self.plist.directed()
        system = self.laplacian.assemble(pairs, self._all(pairs, self.m),
                                         self._all(pairs, self.rho))
        w = system.row_weights
        K = (-(system.L.multiply(w[:, None]))).tocsr()
        self._ppe_divergence = system.divergence
        l_img = None
        if c_img is not None:
            if system.L_images is None:
                raise ValueError(f"laplacian {type(self.laplacian).__name__} assembles its "
                                 "own matrix but gives no L_images for the walls' pressure "
                                 "offsets")
            l_img = system.L_images @ c_img
        return K, w, l_img, system.gradient

    def _step_reference(self, state: State) -> StepReport:
        """Algorithm 1 on directed pairs searched at every step (the straightforward
        form the fused path is checked against)."""
        t_start = time.perf_counter()
        rep = StepReport()
        dt = self.dt
        x_n, v_n = state.x, state.v

        # 1. predict positions
        x_star = x_n + dt * v_n
        t0 = time.perf_counter()
        x_geom = x_star if self.num.geometry == "predicted" else x_n
        pairs = self.pairs(x_geom)
        rep.neighbour_seconds = time.perf_counter() - t0
        rep.n_pairs, rep.n_images = len(pairs.i), pairs.images.n_images
        c_img = self.boundary.pressure_offset(pairs.images, x_geom, self.rho, self.gravity)
        c_all = None if c_img is None else np.concatenate([np.zeros(len(x_n)), c_img])

        t0 = time.perf_counter()
        if self._segment:  # operator work, as in the fused step
            pairs.rho_pair = segment_density(pairs.i, pairs.src[pairs.j], pairs.r, self.rho,
                                             self.setup.dx)
        L, L_div, rep.correction_fallback = self.gradient_correction(pairs)
        # 2. intermediate velocity: viscosity (+ body force when the scene has one)
        a = self.viscous_acceleration(pairs, v_n) if np.any(self.mu) else 0.0
        v_star = v_n + dt * a
        if self.gravity is not None:
            v_star = v_star + dt * self.gravity
        # 3. Dirichlet wall condition (ghosts carry the wall velocity; optional layer)
        v_star = self.boundary_layer(x_star, v_star)
        # 4. pressure Poisson equation  L p = div(v*) / dt
        div_star = self.divergence(pairs, v_star,
                                   None if c_all is None else dt * self.gravity, L=L_div)
        system = self.laplacian.assemble(pairs, self._all(pairs, self.m),
                                         self._all(pairs, self.rho))
        D_ppe = system.divergence  # an exact projection on a divergence of its own
        if D_ppe is not None:
            div_star = _apply_divergence(D_ppe, v_star)
        w = system.row_weights
        K = (-(system.L.multiply(w[:, None]))).tocsr()  # symmetric positive semi-definite
        f = -w * div_star / dt
        if c_all is not None and system.L_images is not None:
            f += w * (system.L_images @ c_img)  # a composed operator's image columns
        elif c_all is not None:  # the images' pressure offsets: L p + l = div(v*)/dt
            a_ij = self.laplacian.pair_coefficients(pairs, self._all(pairs, self.m),
                                                    self._all(pairs, self.rho))
            f += w * pairs.sum_i(np.asarray(a_ij, dtype=float) * c_all[pairs.j])
        rep.operator_seconds = time.perf_counter() - t0

        # 5. solve (pure Neumann: the constant is the null space; free surface: Dirichlet)
        surface = None if self.free_surface is None else _fs.detect(self, pairs=pairs)
        p = (self._solve(K, f, state, rep) if surface is None
             else _fs.solve_dirichlet(self, K, f, surface, state, rep))

        t0 = time.perf_counter()
        # 6. projection (with the exact projection's own gradient when it gives one)
        acc_p = (self.pressure_acceleration(pairs, p, c_all, L=L) if system.gradient is None
                 else np.column_stack([G_a @ p for G_a in system.gradient]))
        if surface is not None:  # the surface's cut supports (sphlab.free_surface)
            acc_p = _fs.correct_gradient(self, acc_p)
        v_new = v_star - dt * acc_p
        # 7. trapezoidal move
        x_new = x_n + 0.5 * dt * (v_n + v_new)
        x_new, v_new, rep.n_reflected, rep.max_outside = self.reflect_into_box(x_new, v_new)

        # diagnostics on the same pairs
        rep.divergence_before = op.rms(div_star)
        rep.divergence_after = op.rms(self.divergence(pairs, v_new, L=L_div) if D_ppe is None
                                      else _apply_divergence(D_ppe, v_new))
        vol_sum = op.summation_density(pairs, self._all(pairs, self.V), self.W0)
        rep.density_error = float(np.max(np.abs(vol_sum - 1.0)))
        rep.operator_seconds += time.perf_counter() - t0

        self.last_pairs = pairs
        return self._finish(state, rep, x_new, v_new, p, dt, t_start)

    # ------------------------------------------------------------------ wall particles
    def _step_walls(self, state: State) -> StepReport:
        """Algorithm 1 with fixed wall particles (``Boundary.wall_particles``), on directed
        pairs searched every step (the reference path's form).

        The walls take their density, viscosity, velocity and pressure from the fluid
        beside them (:class:`sphlab_plugins.wall_particles.WallImages`); their pressure
        p_w = E p + c folded into the PPE gives K = -diag(w) (L_ff + L_fw E), which is not
        symmetric (solved as in :meth:`_solve_walls`). The force of the fluid on each
        obstacle (pressure and viscous parts of the fluid-wall pair sums, N/m) is left in
        ``state.obstacle_forces``."""
        t_start = time.perf_counter()
        rep = StepReport()
        dt = self.dt
        x_n, v_n = state.x, state.v
        N = len(x_n)

        # 1. predict positions; the walls where they are at the time of the geometry
        x_star = x_n + dt * v_n
        predicted = self.num.geometry == "predicted"
        x_geom = x_star if predicted else x_n
        self._t_geom = state.t + dt if predicted else state.t
        t0 = time.perf_counter()
        pairs = self.wall_pairs(x_geom, self._t_geom)
        im = pairs.images
        rep.neighbour_seconds = time.perf_counter() - t0
        rep.n_pairs, rep.n_images = len(pairs.i), im.n_images

        t0 = time.perf_counter()
        # the walls' properties from the adjacent fluid (two fluids: a density jump)
        rho_w = im.extrapolate(self.rho, float(np.mean(self.rho)))
        m_all = im.at_points(self.m, rho_w * self.walls.V)
        rho_all = im.at_points(self.rho, rho_w)
        mu_all = im.at_points(self.mu, im.extrapolate(self.mu, float(np.mean(self.mu))))
        V_all = im.at_points(self.V, self.walls.V)
        # 2. intermediate velocity: viscosity with the extrapolated wall velocity
        visc = None
        if np.any(self.mu):
            visc = self._morris_pair_terms(pairs, im.velocity(v_n), m_all, rho_all, mu_all)
            v_star = v_n + dt * pairs.sum_i(visc)
        else:
            v_star = v_n.copy()
        if self.gravity is not None:
            v_star += dt * self.gravity
        # 3. Dirichlet wall condition (optional layer)
        v_star = self.boundary_layer(x_star, v_star)
        # 4. pressure Poisson equation  L p + l = div(v*) / dt
        hydro = getattr(self.boundary, "pressure", "hydrostatic") == "hydrostatic"
        dv_body = dt * self.gravity if (self.gravity is not None and hydro) else None
        w_all = V_all if self.num.divergence_weight == "volume" else m_all
        div_star = op.divergence(pairs, im.velocity(v_star, dv_body), w_all)
        c_w = im.pressure_constant(self.rho, self.gravity, hydro)
        a_ij = np.asarray(self.laplacian.pair_coefficients(pairs, m_all, rho_all), float)
        A = sp.csr_matrix((a_ij, (pairs.i, im.base[pairs.j])), shape=(N, N + im.n_wall))
        A_w = A[:, N:]
        L = A[:, :N] + A_w @ im.E - sp.diags(np.asarray(A.sum(axis=1)).ravel())
        w = np.asarray(self.laplacian.row_weights(self.m, self.rho), dtype=float)
        K = (-(L.multiply(w[:, None]))).tocsr()
        f = -w * div_star / dt + w * (A_w @ c_w)
        rep.operator_seconds = time.perf_counter() - t0

        # 5. solve (every side a wall or periodic: singular, constants in the null space)
        p = self._solve_walls(K, f, state, rep)

        t0 = time.perf_counter()
        # 6. projection, the walls carrying E p + c
        p_all = im.pressure(p, c_w)
        press = self._pressure_pair_terms(pairs, p_all, V_all, m_all, rho_all)
        v_new = v_star - dt * pairs.sum_i(press)
        # 7. trapezoidal move
        x_new = x_n + 0.5 * dt * (v_n + v_new)
        x_new, v_new, rep.n_reflected, rep.max_outside = self.reflect_into_box(x_new, v_new)
        x_new, v_new, n_in = self.walls.push_out(x_new, v_new, state.t + dt)
        rep.n_reflected += n_in

        # the force of the fluid on each obstacle (N/m), from the fluid-wall pairs: the
        # pressure part in the momentum-conserving form sum m_i m_j (p_i/rho_i^2 +
        # p_j/rho_j^2) grad_i W_ij (what the body feels: a difference form leaves most
        # of p n to the fluid-fluid pairs), pressures relative to the mean of the fluid
        # particles beside the body (a constant exerts no force on a closed body); the
        # viscous part minus the Morris pair terms of the step
        wall = im.wall_of_point()[pairs.j]
        body = np.where(wall >= 0, self.walls.body[np.maximum(wall, 0)], -1)
        forces: dict[str, float] = {}
        for k in range(len(self.walls.obstacles)):
            sel = np.flatnonzero(body == k)
            i_s, j_s = pairs.i[sel], pairs.j[sel]
            m_i = self.m[i_s][:, None]
            p0 = float(np.mean(p[np.unique(i_s)])) if sel.size else 0.0
            c = m_all[j_s] * ((p_all[i_s] - p0) / rho_all[i_s] ** 2
                              + (p_all[j_s] - p0) / rho_all[j_s] ** 2)
            f_p = np.sum(m_i * c[:, None] * pairs.grad_W[sel], axis=0)
            f_v = -np.sum(m_i * visc[sel], axis=0) if visc is not None else np.zeros(2)
            for c, name in enumerate("xy"):
                forces[f"obstacle_{k}_force_{name}_pressure"] = float(f_p[c])
                forces[f"obstacle_{k}_force_{name}_viscous"] = float(f_v[c])
        state.obstacle_forces = forces  # type: ignore[attr-defined]

        # diagnostics on the same pairs
        rep.divergence_before = op.rms(div_star)
        rep.divergence_after = op.rms(op.divergence(pairs, im.velocity(v_new), w_all))
        vol_sum = op.summation_density(pairs, V_all, self.W0)
        rep.density_error = float(np.max(np.abs(vol_sum - 1.0)))
        rep.operator_seconds += time.perf_counter() - t0

        self.last_pairs = pairs
        return self._finish(state, rep, x_new, v_new, p, dt, t_start)

    def _morris_pair_terms(self, pairs: Pairs, v_all: np.ndarray, m_all: np.ndarray,
                           rho_all: np.ndarray, mu_all: np.ndarray) -> np.ndarray:
        """Each directed pair's term of the Morris viscous acceleration of its i
        (length/time^2, shape (P, 2)); their sum over j is :func:`op.morris_viscosity`."""
        i, j = pairs.i, pairs.j
        r2 = pairs.r**2
        eta2 = self.num.viscosity_eta * self.h**2
        c = (m_all[j] * (mu_all[i] + mu_all[j]) * pairs.F * r2
             / (rho_all[i] * rho_all[j] * op.r2_eta(r2, eta2)))
        return c[:, None] * (v_all[i] - v_all[j])

    def _pressure_pair_terms(self, pairs: Pairs, p_all: np.ndarray, V_all: np.ndarray,
                             m_all: np.ndarray, rho_all: np.ndarray) -> np.ndarray:
        """Each directed pair's term of (1/rho) grad p at its i (length/time^2, (P, 2)) in
        the configured form (``numerics.pressure_gradient``), as
        :meth:`pressure_acceleration` sums them."""
        i, j = pairs.i, pairs.j
        if self.num.pressure_gradient == "symmetric":
            c = m_all[j] * (p_all[i] / rho_all[i] ** 2 + p_all[j] / rho_all[j] ** 2)
        elif self.num.pressure_gradient == "harmonic" and not self.uniform:
            c = V_all[j] * 2.0 / (rho_all[i] + rho_all[j]) * (p_all[j] - p_all[i])
        else:
            c = V_all[j] * (p_all[j] - p_all[i]) / rho_all[i]
        return c[:, None] * pairs.grad_W

    def _solve_walls(self, K: sp.csr_matrix, f: np.ndarray, state: State,
                     rep: StepReport) -> np.ndarray:
        """Step 5 for the wall particles' PPE: K 1 = 0 (E has unit row sums), but K is not
        symmetric, so its left null vector y (K^T y = 0) is not the constant: the
        right-hand side is consistent when y . f = 0, and the constant's projection that
        the solvers apply would make it inconsistent. The rows are scaled by y instead
        (computed each step by a solve with K^T, warm-started; ``rep.extra``):
        diag(y) K has the constant as its left and right null vector, diag(y) f is
        orthogonal to it up to the system's own inconsistency (which the projection then
        removes uniformly, as in the symmetric case), and the solution is the one
        orthogonal to the constant."""
        y = self._left_null_vector(K, rep)
        y = y / np.mean(y)
        rep.extra["ppe_inconsistency"] = float(abs(y @ f) / (np.linalg.norm(y)
                                                * (np.linalg.norm(f) or 1.0)))
        # (a non-symmetric Laplacian's y may change sign: its solvers are not CG-type,
        # and a row scaled by a negative y_i is as good)
        if np.min(y) <= 0 and (self.walls is not None
                               or np.min(np.abs(y)) <= 1e-12 * np.max(np.abs(y))):
            # not expected (K is nearly an M-matrix): no scaling
            return self._solve_neumann(K, f, state, rep)
        return self._solve_neumann((sp.diags(y) @ K).tocsr(), y * f, state, rep)

    def _left_null_vector(self, K: sp.csr_matrix, rep: StepReport) -> np.ndarray:
        """y with K^T y = 0, y = beta 1 + z: K^T z = -s (s = K^T 1, the column sums, which
        sum to zero) is consistent; the solver returns z orthogonal to the constant, and
        beta restores the multiple of the constant that projection removed."""
        ones = self.ones
        s = np.asarray(K.sum(axis=0)).ravel()
        scale = float(np.abs(K).sum(axis=1).max()) if K.nnz else 0.0
        if not np.any(np.abs(s) > 1e-13 * max(scale, 1e-300)):
            return ones
        KT = K.T.tocsr()
        if self._adjoint is None:
            self._adjoint = type(self.solver)(**self.solver.get_params())
        z0 = self._y_prev if (self._y_prev is not None and len(self._y_prev) == len(s)) \
            else None
        z, info = self._adjoint.solve(KT, -s, x0=z0, nullspace=ones)
        self._y_prev = z
        r = KT @ z
        beta = -float(s @ r) / float(s @ s)
        y = beta * ones + z
        rep.extra["adjoint_iterations"] = info.iterations
        rep.extra["adjoint_residual"] = float(np.linalg.norm(KT @ y)
                                              / (scale * np.linalg.norm(y) or 1.0))
        return y

    def _finish(self, state: State, rep: StepReport, x_new: np.ndarray, v_new: np.ndarray,
                p: np.ndarray, dt: float, t_start: float) -> StepReport:
        """Shared end of both paths: optional shifting, then commit the new state."""
        if self.num.shifting != "none":
            from .shifting import shift

            x_new, v_new = shift(self, x_new, v_new, dt)
        state.x, state.v, state.p = x_new, v_new, p
        state.t += dt
        state.step += 1
        rep.step_seconds = time.perf_counter() - t_start
        return rep
