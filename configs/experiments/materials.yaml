# The thesis's Fig 4.28: a Stanford dragon (res3) in glass, rough gold ("non-Lambertian") and a
# Lambertian gold-coloured diffuse in the Cornell box (configs/scenes/materials-box.yaml, needs
# the data folder), path traced, scored against a high-spp path-traced reference.
#   jaxray experiment configs/experiments/materials.yaml --out results/materials
#   python experiments/figures.py --out results   (runs it and writes fig_4_28_materials.png)
name: materials
description: Fig 4.28, glass / rough-gold / diffuse-gold dragons in the Cornell box, path tracer
scene: materials-box
film: {width: 256, height: 256}
spp: 256
reference:
  integrator: path
  spp: 4096
  max_depth: 8
  spp_per_pass: 16
methods:
  - name: path
    integrator: path
    max_depth: 8
    spp_per_pass: 8
log_points: 12
snapshots: 4
