# Vortex spin-down exactly as the chapter prints the method: no particle shifting.
# Expected to fail: projection ISPH without shifting clusters particles and blows up
# (see README, "Does the chapter's method survive?"). sphlab detects it, stops the run
# and records status = diverged with the reason; the dataset is still written.
scene: {name: vortex_spindown, placement: poisson_disk}
particles: {n: 14273}
time: {dt: 0.001, t_end: 20.0, output_every: 0.5}
physics: {viscosity: 0.00118, gravity: 0.0}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
# AMG strength threshold 0.05 (pyamg: 0.25) and a coarsest level of up to 300 rows:
# iterations nearly flat in N, 3-13 % cheaper steps (docs/performance.md, session 11)
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, theta: 0.05,
         max_coarse: 300}
shifting: {method: none}
