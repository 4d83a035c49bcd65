# A stably stratified tank at rest: light fluid (density 1, phase 0) over heavy (density 2,
# phase 1), flat interface, gravity on, no tilt. The exact solution is rest with a
# hydrostatic pressure, so every velocity is spurious: rms_speed, max_speed and the
# interface displacement measure the two-phase scheme's error (docs/two_phase.md).
# Walls, start, shifting and the density check: as in rayleigh_taylor.yaml.
# The pairs across the interface take the density integrated along them
# (numerics.interface_density: segment: the piecewise linear hydrostatic pressure is then
# the discrete PPE's solution at the interface too) and the first derivatives are
# renormalised (numerics.gradient_correction: renormalised: the pressure gradient exact
# for a linear pressure, so the cubic spline's 0.9 % lattice moment error no longer
# leaves a part of g unbalanced next to the walls). 5,000 particles, t = 2 s, max speed:
# 1.5e-11 / 1.3e-11 m/s at ratio 2 / 1000 (round-off); the chapter's mean density and
# plain gradients: 2.1e-4 / 2.2e-2 (docs/two_phase.md). --set
# numerics.interface_density=mean --set numerics.gradient_correction=none gives those.
scene: {name: stratified_tank, length: 2.0, height: 1.0, density_ratio: 2.0,
        placement: lattice}
particles: {n: 5000}
time: {dt: 0.001, t_end: 5.0, output_every: 0.5}
physics: {viscosity: 0.0118, gravity: 1.0, viscosity_kind: dynamic}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
# AMG strength threshold 0.05 (pyamg: 0.25) and a coarsest level of up to 300 rows:
# iterations nearly flat in N, 3-13 % cheaper steps (docs/performance.md, session 11)
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, theta: 0.05,
         max_coarse: 300}
boundary: {name: hydrostatic_ghosts}
shifting: {method: fickian}
numerics: {interface_density: segment, gradient_correction: renormalised}
