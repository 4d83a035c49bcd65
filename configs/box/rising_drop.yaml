# The chapter's rising drop as a generic box: a light circular drop (density 1, phase 0)
# in a heavier fluid (density 2, phase 1), [-0.5, 0.5] x [-1, 1], no-slip walls, g = 1.
# The chapter gives only the particle counts (547 drop + 9,873 around): with the same
# spacing everywhere the drop's area is 547/10,420 of the box, radius 0.1828, centred at
# (0, -0.5) (the same choice as the dedicated rising_drop scene).
# Regions override in order: first the whole box heavy, then the drop light.
scene:
  name: box
  size: [1.0, 2.0]
  origin: [-0.5, -1.0]
  regions:
    - {shape: rectangle, bounds: [-0.5, 0.5, -1.0, 1.0], density: 2.0, phase: 1}
    - {shape: circle, centre: [0.0, -0.5], radius: 0.1828, density: 1.0, phase: 0}
  placement: poisson_disk
  relax_steps: 100
particles: {n: 10420}
time: {dt: 0.001, t_end: 10.0, output_every: 0.5}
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
