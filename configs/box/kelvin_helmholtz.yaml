# The chapter's Kelvin-Helmholtz tank as a generic box, in the tank's own frame: light
# fluid (density 1, phase 0) above heavy (density 2, phase 1), flat interface y = 0, tank
# [-5, 5] x [-0.5, 0.5] (the chapter does not give the size; the dedicated
# kelvin_helmholtz scene uses the same), no-slip walls. Tilting the tank by 30 degrees
# (+x end up) is a rotated body force g (-sin 30, -cos 30) with g = 1, given as
# body_force (physics.gravity = 0, which would add (0, -g)).
# 40,960 particles: a 640 x 64 lattice, so the interface falls between two rows.
scene:
  name: box
  size: [10.0, 1.0]
  origin: [-5.0, -0.5]
  density: 1.0
  regions:
    - {shape: rectangle, bounds: [-5.0, 5.0, -0.5, 0.0], density: 2.0, phase: 1}
  body_force: [-0.5, -0.8660254037844386]
  placement: lattice
particles: {n: 40960}
time: {dt: 0.001, t_end: 14.0, output_every: 1.0}
physics: {viscosity: 0.0118, gravity: 0.0}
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
shifting: {method: fickian, coefficient: 10.0}   # as configs/kelvin_helmholtz.yaml
