# Photon-mapping studies (experiments/photons.py): photon-count convergence on the Cornell box with
# a glass sphere and on the Stanford bunny, error against time on the glass-sphere caustic, photon
# tracing throughput. Full size: run on a quiet machine.
res: 128
ref_spp: 16384
seed: 0
convergence:
  scenes: [cornell-glass, bunny-in-box]
  # The thesis's counts (500..8000 against a 10,000 base) and beyond, times photon_scale.
  photon_counts: [500, 1000, 2000, 5000, 8000, 10000, 20000, 50000]
  base_count: 10000
  photon_scale: 10
  spp: 16
  spp_per_pass: 4
  max_depth: 8
  indirect: direct
time:
  scene: configs/scenes/caustic-sphere.yaml
  budgets_s: [5, 10, 20, 40, 80]
  methods: [sppm, photon, path, mitsuba]
  photons_per_pass: 65536
  max_depth: 8
  sppm_initial_radius: 0.01
