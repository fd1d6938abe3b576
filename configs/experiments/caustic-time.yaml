# Equal-time error on pbrt-v3's caustic-glass scene (experiments/caustic_time.py): SPPM with
# photons emitted by the light's own distribution and with half of them aimed at the glass,
# against jaxray's path tracer and Mitsuba 3's path tracer, CPU time on one core each.
# ~8 CPU-minutes pinned (+ the reference: ~4 CPU-minutes, render it on all cores first).
scene: configs/scenes/caustic-glass.yaml
width: 70
height: 100
max_depth: 8
budgets_s: [2, 8, 32]
seed: 0
ref_spp: 32768
ref_spp_per_call: 1024
jaxray:
  sppm:
    type: sppm
    spp_per_pass: 4
    params: {photons_per_pass: 8192, photon_capacity: 4096, initial_radius: 0.002}
  sppm-guided:
    type: sppm
    spp_per_pass: 4
    params: {photons_per_pass: 8192, photon_capacity: 8192, initial_radius: 0.002, guide: 0.5}
  path:
    type: path
    spp_per_pass: 4
    params: {}
mitsuba: {spp_per_call: 16, threads: 1}
