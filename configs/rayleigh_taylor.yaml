# Rayleigh-Taylor instability, chapter 7 (Figs. 7.8, 7.9): heavy fluid (density 2, red,
# phase 1) above light (density 1, blue, phase 0) in [-0.5, 0.5] x [-1, 1], no-slip walls,
# interface y = -0.15 sin(2 pi x), 6,200 Poisson-disk particles per fluid, g = 1.
# Masses m = rho * area / N (scene.masses: chapter gives the chapter's printed masses, which
# imply a density 2.39 times the stated one; see docs/two_phase.md).
# Numerics (docs/boundaries.md, docs/two_phase.md): gravity-consistent wall ghosts
# (hydrostatic_ghosts: the walls hold the fluid under gravity without the chapter's
# boundary layer), a Poisson-disk start relaxed by 100 shifting iterations (a raw sample
# is unstable next to the walls without the layer) and Fickian shifting (without it
# particles cluster and the run diverges). The density check keeps its default (1.0):
# the phase-aware volume error reaches 0.55 in the full run and 0.56-0.72 in the quick
# ones (measured with these settings), 0.02 at rest.
scene: {name: rayleigh_taylor, mode: 2, amplitude: 0.15, density_ratio: 2.0,
        masses: consistent, placement: poisson_disk, relax_steps: 100}
particles: {n: 12400}
time: {dt: 0.001, t_end: 6.0, output_every: 0.5}
physics: {viscosity: 0.0118, gravity: 1.0, viscosity_kind: dynamic}
kernel: {name: cubic_spline, h_ratio: 1.3}
laplacian: {name: cleary_monaghan}
# AMG strength threshold 0.05 (pyamg: 0.25) and a coarsest level of up to 300 rows:
# iterations nearly flat in N, 3-13 % cheaper steps (docs/performance.md, session 11)
solver: {name: pyamg_rs, rtol: 1.0e-8, sweep: forward_backward, theta: 0.05,
         max_coarse: 300}
boundary: {name: hydrostatic_ghosts}
shifting: {method: fickian}
