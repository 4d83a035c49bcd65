# Kernels and smoothing lengths: accuracy against cost (a wider support costs neighbours).
#   sphlab bench configs/studies/kernels.yaml --quick
name: kernels
description: >-
  Smoothing kernels (cubic spline, quintic spline, Wendland C2 and C4) and h / dx on the
  vortex spin-down, N = 1600 ... 14273.
problems:
  spindown: ../vortex_spindown.yaml
set:
  time.t_end: 5.0
  time.output_every: 0.5
axes:
  kernel.name: [cubic_spline, quintic_spline, wendland_c2, wendland_c4]
  kernel.h_ratio: [1.2, 1.3, 1.5]
  particles.n: [1600, 3600, 6400, 14273]
exclude:
  # the quintic spline has a 3h support: at h = 1.5 dx it is 4.5 dx wide, a costly outlier
  - {kernel: quintic_spline, h_ratio: 1.5}
reference:
  particles.n: 40000
limits:
  case_seconds: 14400
quick:
  set: {time.t_end: 1.0, time.dt: 0.004, time.output_every: 0.25}
  axes:
    h_ratio: [1.3]
    particles.n: [400, 900, 1600]
  reference: {particles.n: 6400}
  limits: {case_seconds: 600, reference_seconds: 1200}
