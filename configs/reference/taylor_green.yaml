# Taylor-Green vortex, Re = U L / nu = 100 (nu = 0.01), periodic unit square (no walls, no ghosts).
# Exact: u = -U cos(2 pi x) sin(2 pi y) exp(-8 pi^2 t / Re), v = U sin(2 pi x) cos(2 pi y) ...
# Metrics: relative L1 velocity error at t_end, fitted decay rate of max|v| vs 8 pi^2 / Re.
scene:
  name: box
  size: [1.0, 1.0]
  sides: {left: periodic, right: periodic, bottom: periodic, top: periodic}
  velocity: {profile: taylor_green, U: 1.0}
  placement: lattice
  reference: taylor_green
particles: {n: 2500}
time: {dt: 0.001, t_end: 2.0, output_every: 0.25}
physics: {viscosity: 0.01, gravity: 0.0}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward}
# Without strong shifting the lattice, stretched at the hyperbolic stagnation points, goes
# unstable by t ~ 0.1 (L1 error > 10 %); the Skillen et al. coefficient A = 2 is too weak
# here, A = 10 keeps the error below 1 % (docs/reference_cases.md).
shifting: {method: fickian, coefficient: 10.0}
