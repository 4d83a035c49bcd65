# Dam break with impact pressure (issue 14): Lobovsky et al. (2014), H = 300 mm. A water
# column 0.6 m long and H = 0.3 m high is released in a tank 1.61 m long with an open top;
# the pressure on the far wall is sampled by probes at the experiment's sensors 1, 3 and 4
# (3, 30 and 80 mm above the floor) and compared with its records
# (sphlab/data/lobovsky2014_wall_pressure_sensor*.csv; metric_impact_*: arrival time,
# peak, mean after the impact; figure *_impact.png), to tau = t sqrt(g/H) = 6.9.
# Water's viscosity on free-slip walls (with no-slip walls at this viscosity the surge tip
# diverges; docs/free_surface.md) and tension clipping. The symmetric pressure gradient
# is the negative adjoint of the difference divergence, so the projection cannot add
# energy: with the harmonic form the impact adds 10 % of the flow's energy within
# 0.15 s and the splash blows up (the mechanical-energy check stops it; docs/free_surface.md).
#   sphlab run configs/reference/dam_break_lobovsky.yaml     # H/dx = 20, 800 particles
scene:
  name: box
  size: [1.61, 0.6]
  sides: {left: free_slip, right: free_slip, bottom: free_slip, top: open}
  fill: [{shape: rectangle, bounds: [0.0, 0.6, 0.0, 0.3]}]
  density: 1000.0
  reference: dam_break
particles: {n: 800}                # H / dx = 20
time: {dt: 1.0e-3, t_end: 1.2, output_every: 0.05, adaptive: true, cfl: 0.25}
physics: {viscosity: 1.0e-6, viscosity_kind: kinematic, gravity: 9.81}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
solver: {name: pyamg_cg, rtol: 1.0e-8}
boundary: {name: hydrostatic_ghosts}
shifting: {method: fickian}
numerics: {pressure_gradient: symmetric}
free_surface: {detection: divergence, clip_tension: true}
probes:
  - {position: [1.6097, 0.003], quantities: [pressure], name: sensor1}
  - {position: [1.6097, 0.030], quantities: [pressure], name: sensor3}
  - {position: [1.6097, 0.080], quantities: [pressure], name: sensor4}
checkpoint: {every_steps: 0, every_minutes: 0}
