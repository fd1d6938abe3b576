# A tiny experiment for tests and for trying the runner: 16x16 Cornell box, a 2x2 sweep
# (structure x samples per pixel) of the path tracer, and Mitsuba 3's path tracer when installed.
#   jaxray experiment configs/experiments/smoke.yaml --out results/smoke
name: smoke
description: 16x16 Cornell box, path tracer over {bvh, brute} x {4, 8} spp, Mitsuba peer
scene: cornell-box
film: {width: 16, height: 16}
seed: 0
reference:
  integrator: path
  spp: 64
  max_depth: 4
methods:
  - name: path
    integrator: path
    max_depth: 4
    spp_per_pass: 2
    sweep:
      accel: [bvh, brute]
  - name: mitsuba
    renderer: mitsuba
    max_depth: 4
    spp_per_pass: 2
sweep:
  spp: [4, 8]
log_points: 4
snapshots: 2
