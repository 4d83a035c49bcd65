# How do the pressure solvers' iterations and times grow with the particle count?
# Every registered linear solver on the vortex spin-down over a refinement series, all at
# the same relative tolerance: their errors agree (they solve the same system), their
# costs do not. The study table reports median/max iterations and ms per step.
#   sphlab bench configs/studies/solvers.yaml --quick
name: solvers
description: >-
  Linear solvers of the PPE (pyamg AMG variants, Krylov methods with Jacobi and ILU
  preconditioners, sparse direct) on the vortex spin-down, N = 1600 ... 40000.
problems:
  spindown: ../vortex_spindown.yaml
set:
  time.t_end: 2.0
  time.output_every: 0.5
axes:
  solver:
    key: solver
    values:
      - {name: pyamg_cg, rtol: 1.0e-8}
      - {name: pyamg_sa, rtol: 1.0e-8}
      - {name: pyamg_rs, rtol: 1.0e-8}
      - {name: cg_jacobi, rtol: 1.0e-8, maxiter: 5000}
      - {name: cg_ilu, rtol: 1.0e-8}
      - {name: bicgstab_ilu, rtol: 1.0e-8}
      - {name: gmres_ilu, rtol: 1.0e-8}
      - {name: direct}
  particles.n: [1600, 3600, 6400, 14273, 40000]
reference:
  particles.n: 57092
limits:
  case_seconds: 14400
quick:
  set: {time.t_end: 0.5, time.dt: 0.004, time.output_every: 0.25}
  axes:
    solver: [pyamg_cg, pyamg_sa, cg_jacobi, cg_ilu, direct]
    particles.n: [400, 900, 1600, 3600]
  exclude:
    # sparse LU grows fastest with N: about 10 minutes at 3600 particles on two busy cores
    - {solver: direct, n: 3600}
  reference: {particles.n: 6400}
  limits: {case_seconds: 600, reference_seconds: 1200}
