# How do the pressure solvers' iterations and times grow with the particle count?
# Every registered linear solver on the vortex spin-down over a refinement series, all at
# the same relative tolerance: their errors agree (they solve the same system), their
# costs do not. The study table reports median/max iterations and ms per step.
# The dt_mode axis measures what the adaptive time step (time.adaptive) costs in accuracy
# and saves in time, with the configs' solver (pyamg_rs, forward/backward sweeps): fixed
# dt = 0.001 (the chapter's) against dt = min(CFL 0.25, viscous, body-force limits) capped
# at 0.01 (adaptive) or only by those limits (adaptive_limits, cap 1 s). All are measured
# against the same reference run (fixed dt: the numerical axes are dropped from the
# reference). Measured: docs/performance.md, "Adaptive time step".
#   sphlab bench configs/studies/solvers.yaml --quick
name: solvers
description: >-
  Linear solvers of the PPE (pyamg AMG variants, Krylov methods with Jacobi and ILU
  preconditioners, sparse direct) on the vortex spin-down, N = 1600 ... 40000.
problems:
  spindown: ../vortex_spindown.yaml
axes:
  solver:
    key: solver
    values:
      - {name: pyamg_cg, rtol: 1.0e-8}
      - {name: pyamg_sa, rtol: 1.0e-8}
      - {name: pyamg_rs, rtol: 1.0e-8}
      - {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, label: pyamg_rs_fb}
      - {name: cg_jacobi, rtol: 1.0e-8, maxiter: 5000}
      - {name: cg_ilu, rtol: 1.0e-8}
      - {name: bicgstab_ilu, rtol: 1.0e-8}
      - {name: gmres_ilu, rtol: 1.0e-8}
      - {name: direct}
  particles.n: [1600, 3600, 6400, 14273, 40000]
  dt_mode:
    key: time  # the whole time section (adaptive needs a larger cap than the fixed dt)
    values:
      - {label: fixed, dt: 0.001, t_end: 2.0, output_every: 0.5}
      - {label: adaptive, adaptive: true, cfl: 0.25, dt: 0.01, t_end: 2.0, output_every: 0.5}
      - {label: adaptive_limits, adaptive: true, cfl: 0.25, dt: 1.0, t_end: 2.0,
         output_every: 0.5}
cases:
  # every solver at the fixed dt; the adaptive step with the configs' solver only
  - {dt_mode: fixed}
  - {dt_mode: [adaptive, adaptive_limits], solver: pyamg_rs_fb}
reference:
  particles.n: 57092
limits:
  case_seconds: 14400
quick:
  axes:
    solver: [pyamg_cg, pyamg_sa, pyamg_rs_fb, cg_jacobi, cg_ilu, direct]
    particles.n: [400, 900, 1600, 3600]
    dt_mode:
      - {label: fixed, dt: 0.004, t_end: 0.5, output_every: 0.25}
      - {label: adaptive, adaptive: true, cfl: 0.25, dt: 0.02, t_end: 0.5,
         output_every: 0.25}
      - {label: adaptive_limits, adaptive: true, cfl: 0.25, dt: 0.5, t_end: 0.5,
         output_every: 0.25}
  exclude:
    # sparse LU grows fastest with N: about 10 minutes at 3600 particles on two busy cores
    - {solver: direct, n: 3600}
  reference: {particles.n: 6400}
  limits: {case_seconds: 600, reference_seconds: 1200}
