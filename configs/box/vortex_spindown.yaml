# The chapter's vortex spin-down written as a generic box (compare configs/vortex_spindown.yaml,
# the dedicated scene): [0,1]^2, no-slip walls, rigid rotation u = 0.25 (y - 0.5),
# v = 0.25 (0.5 - x), Poisson-disk particles regularised by 100 relaxation steps
# (as the dedicated scene does), no body force.
scene:
  name: box
  size: [1.0, 1.0]
  sides: {left: no_slip, right: no_slip, bottom: no_slip, top: no_slip}
  velocity: {profile: rigid_rotation, omega: 0.25, centre: [0.5, 0.5]}
  placement: poisson_disk
  relax_steps: 100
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
