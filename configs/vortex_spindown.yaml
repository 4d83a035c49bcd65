# Vortex spin-down, chapter 7 (Figs. 7.3-7.5, 7.7): low viscosity.
# Projection ISPH without shifting clusters particles and blows up within the first second
# (see README, "Does the chapter's method survive?"); shifting is therefore on.
# configs/vortex_spindown_noshift.yaml reproduces the failure with shifting off.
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
shifting: {method: fickian}
