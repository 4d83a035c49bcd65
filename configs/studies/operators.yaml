# Consistent operators (issue 17): what do the corrected gradient, the second-order
# consistent Laplacian and the exact projection buy against what they cost?
# Five operator sets, as explicit cases of four axes (viscous: numerics.viscous_term):
#   default     gradient_correction none,          Morris viscosity,     cleary_monaghan,  pyamg_rs
#   corrected   renormalised (L_i = M_i^-1),       Morris,               cleary_monaghan,  pyamg_rs
#   corr+visc   renormalised,                      consistent viscosity, cleary_monaghan,  pyamg_rs
#   consistent  renormalised,                      consistent viscosity, fatehi_manzari,   direct
#   exact       renormalised,                      Morris,               exact_projection, direct
# and corr+visc again with the locally extrapolated step (time.scheme: richardson: second
# order in dt, three step evaluations), the configuration whose Taylor-Green error
# converges (docs/operators.md, session 11), and with the two-scale consistent viscous
# term (numerics.viscous_term: consistent_two_scale, the kernel's h^2 smoothing error
# cancelled: session 12).
# (fatehi_manzari, non-symmetric, refuses the CG-type solvers: sphlab.compat; the
# exact projection D diag(1/m) D^T diag(V) is symmetric, but direct is its fastest) on the
# Taylor-Green vortex (exact solution: relative L1 error), the vortex spin-down and
# Rayleigh-Taylor (against a reference run of the default operators at 4x N).
#   sphlab bench configs/studies/operators.yaml --quick -o out/operators_quick
#   sphlab bench configs/studies/operators.yaml          # hours on two cores
name: operators
description: >-
  Default SPH operators against the renormalised gradient, the Fatehi-Manzari consistent
  Laplacian and the exact projection D G (G = -D^*, the adjoint gradient) on Taylor-Green, the spin-down and
  Rayleigh-Taylor.
problems:
  taylor_green:
    config: ../reference/taylor_green.yaml
    reference: {use: exact, metric: l1_error}
  spindown: ../vortex_spindown.yaml
  rayleigh_taylor: ../rayleigh_taylor.yaml
axes:
  correction:
    key: numerics.gradient_correction
    values: [none, renormalised]
  viscous:
    key: numerics.viscous_term
    values: [morris, consistent, consistent_two_scale]
  laplacian.name: [cleary_monaghan, fatehi_manzari, exact_projection]
  solver:
    key: solver
    values:
      - {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward}
      # sparse LU, refactorised every step: GMRES keeps the ILU of the first matrix and
      # its iterations grow to maxiter within 0.6 s of Taylor-Green (measured at 625)
      - {name: direct, rtol: 1.0e-8}
    labels: [pyamg_rs, direct]
    physical: false
  particles.n: [2500, 10000]
  scheme:
    key: time.scheme
    values: [first_order, richardson]
cases:
  - {correction: none, viscous: morris, laplacian: cleary_monaghan, solver: pyamg_rs,
     scheme: first_order}
  - {correction: renormalised, viscous: [morris, consistent], laplacian: cleary_monaghan,
     solver: pyamg_rs, scheme: first_order}
  - {correction: renormalised, viscous: [consistent, consistent_two_scale],
     laplacian: cleary_monaghan, solver: pyamg_rs, scheme: richardson}
  - {correction: renormalised, viscous: consistent, laplacian: fatehi_manzari,
     solver: direct, scheme: first_order}
  - {correction: renormalised, viscous: morris, laplacian: exact_projection,
     solver: direct, scheme: first_order}
set:
  time.t_end: 2.0
reference:
  scale: 4
limits:
  case_seconds: 14400
quick:
  set: {time.t_end: 0.5, time.output_every: 0.25}
  axes:
    particles.n: [400, 900]
  reference: {scale: 4}
  limits: {case_seconds: 600, reference_seconds: 1200}
