# Equal-time error on pbrt-v3's caustic-glass scene with its own spot light
# (configs/scenes/caustic-glass-spot.yaml; experiments/caustic_time.py): SPPM with photons
# emitted by the spot's own distribution and with half of them aimed at the glass, against
# jaxray's path tracer and Mitsuba 3's path tracer, CPU time on one core each. The spot is a
# delta light, so neither path tracer can render the caustic under the glass (L S+ D E): the
# reference is a long jaxray SPPM render (two independent halves), cross-checked against
# Mitsuba's light tracer where the camera sees the floor (--crosscheck).
scene: configs/scenes/caustic-glass-spot.yaml
width: 35
height: 50
max_depth: 8
budgets_s: [1, 4, 16]
seed: 0
reference:
  type: sppm
  params: {photons_per_pass: 65536, photon_capacity: 32768, initial_radius: 0.003}
ref_spp: 256
ref_spp_per_call: 1
crosscheck_spp: 4096
jaxray:
  sppm:
    type: sppm
    spp_per_pass: 1
    params: {photons_per_pass: 8192, photon_capacity: 4096, initial_radius: 0.003}
  sppm-guided:
    type: sppm
    spp_per_pass: 1
    params: {photons_per_pass: 8192, photon_capacity: 8192, initial_radius: 0.003, guide: 0.5}
  path:
    type: path
    spp_per_pass: 4
    params: {}
mitsuba: {spp_per_call: 16, threads: 1}
