# Stability at the extremes: the largest stable time step dt_max, found by bisection on
# dt (not read off a grid), against viscosity, density ratio, particle disorder and every
# kernel x Laplacian plugin, drawn against the theoretical limits (viscous 0.125 h^2/nu,
# advective 0.25 h/U, body force 0.25 sqrt(h/g)). A case is stable when it runs the
# horizon (the longer of `steps` steps and `flow_throughs` x L/U) without a check firing;
# the horizon is the same for every point of a part, --quick included.
#   sphlab bench configs/studies/extremes.yaml --quick --workers 1   # out/extremes_quick
#   sphlab bench configs/studies/extremes.yaml                       # N = 1600, 400 steps
# Each part runs into DIR/<part>/ (study.nc, table.txt, envelope_*.png); DIR/envelopes.txt
# holds every envelope side by side. A boundary axis (`boundary.name: [...]`) can be added
# to any part like any other dotted key.
name: extremes
description: >-
  Largest stable dt by bisection against viscosity (spin-down with and without shifting),
  density ratio (Rayleigh-Taylor, stratified tank), particle disorder and every kernel x
  Laplacian.
set:
  particles.n: 1600
  time.output_every: 1000.0     # no snapshots between t = 0 and the end: stability only
  checkpoint.every_steps: 0
  checkpoint.every_minutes: 0
  solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward}
stability:
  horizon: {steps: 400, flow_throughs: 0.25}
  envelope: {dt: [1.0e-5, 0.5], rtol: 0.1, expand: 4, start: limit}
reference:
  use: none
limits:
  case_seconds: 3600
quick:
  set: {particles.n: 400}
  stability:
    horizon: {steps: 100, flow_throughs: 0.25}
  limits: {case_seconds: 300}
parts:
  # viscosity 1e-5 ... 1 on the spin-down, with and without Fickian shifting (without it
  # the runs fail after a time t_fail that the table reports)
  viscosity:
    problems:
      spindown: ../vortex_spindown.yaml
    axes:
      physics.viscosity: [1.0e-5, 1.0e-4, 1.0e-3, 1.0e-2, 1.0e-1, 1.0]
      shifting.method: [none, fickian]
    quick:
      axes:
        physics.viscosity: [1.0e-5, 1.0e-3, 1.0e-1, 1.0]
  # density ratio 1 ... 1000: Rayleigh-Taylor (heavy over light) and the stably stratified
  # tank at rest (light over heavy); the dynamic viscosity of both fluids is the config's
  density_ratio:
    problems:
      rayleigh_taylor: ../rayleigh_taylor.yaml
      stratified_tank: ../stratified_tank.yaml
    axes:
      scene.density_ratio: [1.0, 10.0, 100.0, 1000.0]
    quick:
      set: {particles.n: 600}
  # disorder of the start: lattice, Poisson-disk relaxed by 100 shifting iterations (the
  # shipped spin-down), raw Poisson-disk; the placements have no jittered lattice
  disorder:
    problems:
      spindown: ../vortex_spindown.yaml
    axes:
      start:
        key: scene
        values:
          - {name: vortex_spindown, placement: lattice, label: lattice}
          - {name: vortex_spindown, placement: poisson_disk, relax_steps: 100,
             label: poisson_relaxed}
          - {name: vortex_spindown, placement: poisson_disk, relax_steps: 0,
             label: poisson_raw}
        physical: false
      shifting.method: [none, fickian]
  # every kernel x every Laplacian, spin-down with shifting, at a CFL-limited and a
  # viscosity-limited viscosity; the indefinite kernel_second_derivative Laplacian needs a
  # non-symmetric solver (BiCGStab-ILU), the non-symmetric fatehi_manzari and the
  # exact_projection (symmetric, direct its fastest) the direct solver (docs/operators.md),
  # the others get the AMG-CG of
  # the configs
  plugins:
    problems:
      spindown: ../vortex_spindown.yaml
    set: {shifting.method: fickian}
    axes:
      kernel.name: [cubic_spline, quintic_spline, wendland_c2, wendland_c4]
      laplacian.name: [cleary_monaghan, arithmetic_mean, morris, kernel_second_derivative,
                       fatehi_manzari, exact_projection, exact_projection_difference]
      solver:
        key: solver
        values:
          - {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, label: amg_cg}
          - {name: bicgstab_ilu, rtol: 1.0e-8, label: bicgstab_ilu}
          - {name: direct, rtol: 1.0e-8, label: direct}
        physical: false
      physics.viscosity: [1.0e-3, 1.0e-1]
    cases:
      - {laplacian: [cleary_monaghan, arithmetic_mean, morris], solver: amg_cg}
      - {laplacian: kernel_second_derivative, solver: bicgstab_ilu}
      - {laplacian: [fatehi_manzari, exact_projection, exact_projection_difference],
         solver: direct}
    quick:
      axes:
        physics.viscosity: [1.0e-3]
