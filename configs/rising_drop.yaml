# Rising drop ("gota"), chapter 7 (Figs. 7.11-7.13): a circular light drop (density 1,
# blue, phase 0, 547 particles) rises through a fluid twice as dense (red, phase 1, 9,873
# particles), no-slip walls, g = 1. The chapter gives neither the box nor the radius: the
# box is the Rayleigh-Taylor box [-0.5, 0.5] x [-1, 1] and the radius follows from the
# counts at equal particle spacing, pi R^2 / 2 = 547 / 10,420 -> R = 0.1828 (radius: 0);
# the drop starts at (0, -0.5). See docs/two_phase.md.
# Walls, start, shifting and the density check: as in rayleigh_taylor.yaml.
scene: {name: rising_drop, width: 1.0, height: 2.0, radius: 0.0, center_x: 0.0,
        center_y: -0.5, density_ratio: 2.0, placement: poisson_disk, relax_steps: 100}
particles: {n: 10420}
time: {dt: 0.001, t_end: 10.0, output_every: 0.5}
physics: {viscosity: 0.0118, gravity: 1.0, viscosity_kind: dynamic}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
# AMG strength threshold 0.05 (pyamg: 0.25) and a coarsest level of up to 300 rows:
# iterations nearly flat in N, 3-13 % cheaper steps (docs/performance.md, session 11)
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, theta: 0.05,
         max_coarse: 300}
boundary: {name: hydrostatic_ghosts}
shifting: {method: fickian}
