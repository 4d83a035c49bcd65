# Dam break (issue 14): a water column of width a = 2.25 in = 0.05715 m and height 2a
# (Martin & Moyce 1952, n^2 = 2) released at t = 0 in a tank 4a long and 3a high with an
# open top. The surge front Z = z/a and the residual column height are compared with
# Martin & Moyce (1952) and Koshizuka & Oka (1996) up to T = t sqrt(2g/a) = 3
# (metric_front_error_*, metric_front_time_offset_*, metric_height_error_*; tables in
# sphlab/data/). The run ends at T = 3.05, when the surge reaches the far wall: the impact
# is the subject of configs/reference/dam_break_lobovsky.yaml.
# Water's kinematic viscosity (1e-6 m^2/s) on free-slip walls: the viscous layer,
# sqrt(nu t) = 0.4 mm at T = 3, is a third of dx at a/dx = 40, and with no-slip ghosts at
# this viscosity the run diverges unless --set shifting.wall_images=slip (the shift's
# velocity correction then ignores the unresolved no-slip jump; docs/free_surface.md,
# "No-slip walls at water's viscosity"); with --set numerics.divergence_wall_images=slip
# as well no particle is thrown ahead of the surge and the front errors are free
# slip's. The SPH front leads the
# experiments by a constant time (T 0.27) and keeps their speed (docs/free_surface.md).
# The symmetric pressure gradient is the negative adjoint of the difference divergence:
# the projection cannot add energy, which at the far-wall impact the harmonic form does.
#   sphlab run configs/reference/dam_break.yaml          # a/dx = 40, 3,200 particles
scene:
  name: box
  size: [0.2286, 0.17145]          # 4a x 3a
  sides: {left: free_slip, right: free_slip, bottom: free_slip, top: open}
  fill: [{shape: rectangle, bounds: [0.0, 0.05715, 0.0, 0.1143]}]
  density: 1000.0
  reference: dam_break
particles: {n: 3200}               # a / dx = 40
time: {dt: 2.5e-4, t_end: 0.1646, output_every: 0.02, adaptive: true, cfl: 0.25}   # T = 3.05
physics: {viscosity: 1.0e-6, viscosity_kind: kinematic, gravity: 9.81}   # water
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
solver: {name: pyamg_cg, rtol: 1.0e-8}
boundary: {name: hydrostatic_ghosts}
shifting: {method: fickian}
numerics: {pressure_gradient: symmetric}
free_surface: {detection: divergence}
probes:
  - {position: [0.1143, 0.0057], name: floor_2a}   # the surge passing x = 2a
checkpoint: {every_steps: 0, every_minutes: 0}
