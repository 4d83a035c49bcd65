# Kelvin-Helmholtz instability in a tilted tank (Thorpe's experiment), chapter 7
# (Figs. 7.14-7.16): light fluid (density 1, blue, phase 0) over heavy (density 2, red,
# phase 1), flat interface, 20,000 particles per fluid, tank tilted 30 degrees (gravity
# rotated in the tank's frame), g = 1. The chapter does not give the tank: 30 x 3 is long
# enough that the fronts from the end walls reach the middle only at about t = 14 s, and
# tall enough for the viscous shear layer (about 1.4 thick by t = 14 s); docs/two_phase.md.
# Poisson-disk positions: their irregularity seeds the billows (on a lattice the middle of
# the tank stays flat until the fronts from the end walls arrive).
# Walls, start, shifting and the density check: as in rayleigh_taylor.yaml.
# The time series is recorded every 10th step (0.01 s): its interface diagnostics cost
# ~10 ms a record at 40,000 particles, 140 s of a 14,000-step run if taken every step.
scene: {name: kelvin_helmholtz, length: 30.0, height: 3.0, tilt: 30.0, density_ratio: 2.0,
        placement: poisson_disk, middle: 0.2, relax_steps: 100}
particles: {n: 40000}
time: {dt: 0.001, t_end: 14.0, output_every: 0.5, record_every: 10}
physics: {viscosity: 0.0118, gravity: 1.0, viscosity_kind: dynamic}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
# AMG strength threshold 0.05 (pyamg: 0.25) and a coarsest level of up to 300 rows:
# iterations nearly flat in N, 3-13 % cheaper steps (docs/performance.md, session 11)
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, theta: 0.05,
         max_coarse: 300}
boundary: {name: hydrostatic_ghosts}
# Fickian shifting with A = 10 (not the default 2): without the boundary layer the
# gravity currents' impact on the end walls (t ~ 6-7 s) opens voids that A = 2 does not
# close (5,000 particles, dt 0.002: diverged at t = 6.7 s; the quick run at t = 6.3 s with
# a detached pair of particles); with A = 10 both run to the end, with the early shear
# unchanged (du slope error +0.08 % against +0.43 % at 5,000 particles, t <= 2 s) and the
# worst volume error 0.37 instead of 0.73 (docs/boundaries.md).
shifting: {method: fickian, coefficient: 10.0}
