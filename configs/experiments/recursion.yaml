# The thesis's Fig 4.29: a glass dragon in front of a mirror (configs/scenes/dragon-mirror.yaml,
# needs the data folder) by Whitted ray tracing at recursion depths 2, 3 and 4 (max_depth counts
# ray generations: 2 = direct light at the first hit plus the emitters seen through one specular
# bounce). The reference is the path tracer (all light transport), so the error shows what each
# recursion depth misses.
#   jaxray experiment configs/experiments/recursion.yaml --out results/recursion
#   python experiments/figures.py --out results   (runs it and writes fig_4_29_recursion.png)
name: recursion
description: Fig 4.29, Whitted recursion 2 / 3 / 4 on a glass dragon in front of a mirror
scene: dragon-mirror
film: {width: 256, height: 256}
spp: 16
reference:
  integrator: path
  spp: 1024
  max_depth: 12
  spp_per_pass: 16
methods:
  - name: whitted
    integrator: whitted
    spp_per_pass: 4
    sweep: {max_depth: [2, 3, 4]}
log_points: 4
snapshots: 2
