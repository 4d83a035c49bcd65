# The chapter's four problems at the chapter's parameters (Section 7.2): spin-down at both
# viscosities, Rayleigh-Taylor with both perturbations, the rising drop and the tilted
# Kelvin-Helmholtz tank, with the chapter's method (cleary_monaghan Laplacian, AMG-CG)
# against its alternatives (thesis.yaml runs the chapter's method alone, once each). Each problem is measured against a high-resolution reference run of
# itself through its scene's reference_variables (spin-down: max_speed; two-phase scenes:
# their tip heights, centroid, layer velocity difference, ...).
#   sphlab bench configs/studies/thesis_variants.yaml --quick   # each problem's --quick
#   sphlab bench configs/studies/thesis_variants.yaml           # chapter resolutions: days
name: thesis_variants
description: >-
  Chapter 7's four problems at its parameters, with the chapter's Laplacian and solver
  against the alternatives.
problems:
  spindown: ../vortex_spindown.yaml
  spindown_viscous: ../vortex_spindown_viscous.yaml
  rayleigh_taylor: ../rayleigh_taylor.yaml
  rayleigh_taylor_long_wave: ../rayleigh_taylor_long_wave.yaml
  rising_drop: ../rising_drop.yaml
  kelvin_helmholtz: ../kelvin_helmholtz.yaml
axes:
  laplacian.name: [cleary_monaghan, arithmetic_mean, morris]
  solver:
    key: solver
    values:
      - {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward}
      - {name: cg_ilu, rtol: 1.0e-8}
reference:
  scale: 2
limits:
  case_seconds: 172800
quick:
  # every problem at its own --quick (the scene's reduced N and dt), 1 s of flow
  set: {time.t_end: 1.0, time.output_every: 0.5}
  axes:
    laplacian: [cleary_monaghan, morris]
    solver: [pyamg_rs]
  reference: {scale: 4}
  limits: {case_seconds: 900, reference_seconds: 3600}
