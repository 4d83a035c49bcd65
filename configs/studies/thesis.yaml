# The whole chapter: its four problems at its parameters (Section 7.2), once each with the
# chapter's method as configured in configs/*.yaml (cleary_monaghan Laplacian, AMG-CG to
# rtol 1e-8, dt = 0.001, the chapter's particle counts): spin-down at both viscosities
# (20 s), Rayleigh-Taylor with both perturbations (6 s), the rising drop (10 s) and the
# tilted Kelvin-Helmholtz tank (14 s). No reference runs: these are the runs the chapter
# shows; configs/studies/thesis_variants.yaml compares Laplacians and solvers on them.
#   sphlab bench configs/studies/thesis.yaml --workers 2 -o out/thesis   # about 1 h, 2 cores
#   sphlab bench configs/studies/thesis.yaml --quick                     # minutes
name: thesis
description: >-
  Chapter 7's four problems (six configurations) at its parameters, the chapter's method.
problems:
  # the longest first, so that two workers finish together
  kelvin_helmholtz: ../kelvin_helmholtz.yaml
  spindown: ../vortex_spindown.yaml
  spindown_viscous: ../vortex_spindown_viscous.yaml
  rayleigh_taylor: ../rayleigh_taylor.yaml
  rayleigh_taylor_long_wave: ../rayleigh_taylor_long_wave.yaml
  rising_drop: ../rising_drop.yaml
reference:
  use: none
limits:
  case_seconds: 14400
quick:
  # every problem at its own --quick (the scene's reduced N and dt), 1 s of flow
  set: {time.t_end: 1.0, time.output_every: 0.5}
  limits: {case_seconds: 900}
