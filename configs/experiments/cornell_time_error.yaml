# Error against render time on the Cornell box (Mitsuba's cbox, built in) for every registered
# integrator that accepts the scene, and Mitsuba 3's path tracer on the same scene when installed.
#   jaxray experiment configs/experiments/cornell_time_error.yaml --out results/cornell_time_error
# Each method renders 1024 spp progressively; 24 log-spaced passes are scored against a 16384 spp
# path-traced reference (cached under OUT/reference, resumable). Figures: OUT/error_vs_time.png,
# OUT/equal_time.png; table: OUT/runs.csv (efficiency = 1 / (MSE * seconds)).
name: cornell_time_error
description: Cornell box 128x128, max depth 6, time vs error for every integrator + Mitsuba 3
scene: cornell-box
film: {width: 128, height: 128}
spp: 1024
seed: 0
reference:
  integrator: path
  spp: 16384
  max_depth: 6
  spp_per_pass: 64
methods:
  - name: path
    integrator: path
    max_depth: 6
    spp_per_pass: 8
  # every other registered integrator, with its default parameters (registry.make must accept
  # the scene); the ones below do not estimate the same radiance (AOVs, rasterisation)
  - name: others
    integrator: "*"
    max_depth: 6
    spp_per_pass: 8
    exclude: [raycast, zbuffer]
  - name: mitsuba
    renderer: mitsuba
    max_depth: 6
    spp_per_pass: 8
log_points: 24
snapshots: 8
