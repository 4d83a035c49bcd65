# The chapter's Rayleigh-Taylor second case (7-6) as a generic box: heavy fluid (density 2,
# phase 1) above the interface y = -0.15 sin(pi x), light fluid (density 1, phase 0)
# below, in [-0.5, 0.5] x [-1, 1] with no-slip walls, g = 1. Consistent masses
# m = rho * area / N (the chapter's printed masses are not expressible, docs/scenes.md).
scene:
  name: box
  size: [1.0, 2.0]
  origin: [-0.5, -1.0]
  density: 1.0
  regions:
    - {shape: sine, side: above, mean: 0.0, amplitude: -0.15, wavelength: 2.0,
       density: 2.0, phase: 1}
  placement: poisson_disk
  relax_steps: 100
particles: {n: 12400}
time: {dt: 0.001, t_end: 6.0, output_every: 0.5}
physics: {viscosity: 0.0118, gravity: 1.0}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
# AMG strength threshold 0.05 (pyamg: 0.25) and a coarsest level of up to 300 rows:
# iterations nearly flat in N, 3-13 % cheaper steps (docs/performance.md, session 11)
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, theta: 0.05,
         max_coarse: 300}
# The numerics of the dedicated two-phase scenes (configs/*.yaml, docs/two_phase.md):
# gravity-consistent wall ghosts (no boundary layer), a relaxed start, Fickian shifting,
# the default density check (1.0).
boundary: {name: hydrostatic_ghosts}
shifting: {method: fickian}
