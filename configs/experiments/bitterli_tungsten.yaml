# The Bitterli Cornell box (pbrt-v4 import) against Tungsten's own render (the data folder's
# TungstenRender.exr, 1024x1024, box-averaged 8x8 down to the film), jaxray's path tracer and
# Mitsuba 3's on the same imported scene.
#   jaxray experiment configs/experiments/bitterli_tungsten.yaml --out results/bitterli_tungsten
name: bitterli_tungsten
description: Bitterli Cornell box (pbrt-v4) 128x128 vs the Tungsten reference, jaxray vs Mitsuba 3
scene: data:cornell/bitterli_cornell-box/scene-v4.pbrt
film: {width: 128, height: 128}
spp: 1024
reference:
  image: data:cornell/bitterli_cornell-box/TungstenRender.exr
methods:
  - name: path
    integrator: path
    spp_per_pass: 8
  - name: mitsuba
    renderer: mitsuba
    spp_per_pass: 8
log_points: 24
