# A minute-scale check of experiments/photons.py (tiny images, few photons): not for numbers.
res: 16
ref_spp: 256
convergence:
  scenes: [cornell-glass]
  photon_counts: [500, 2000, 10000]
  base_count: 10000
  photon_scale: 2
  spp: 4
  spp_per_pass: 4
  max_depth: 6
  indirect: direct
time:
  budgets_s: [1, 3]
  methods: [sppm, path, mitsuba]
  photons_per_pass: 8192
  max_depth: 6
  sppm_initial_radius: 0.02
