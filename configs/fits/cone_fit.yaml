# `jaxray fit configs/fits/cone_fit.yaml --out results/cone_fit`: fit the Gaussian cone estimator's
# global radius on one view of the Cornell box against a path-traced reference, then evaluate it on
# a held-out view and on a fresh photon set (docs/cone-estimator.md). Small sizes: minutes on 2 cores.
scene: cornell-box
width: 32
height: 32
photons: {num: 20000, seed: 1}
fresh_photon_seed: 2
max_depth: 6
spp: 4                 # camera samples per pixel of the fitted views (their visible points)
k: 96                  # neighbours kept per sample
kernel: gaussian
shape: 4.0
model: global          # global | per_map | adaptive
# radius: 24           # initial radius; default: 5 % of the bounding-sphere radius (Mitsuba 0.6)
maps: single           # single | caustic_global
solver: lm             # lm (Levenberg-Marquardt) | bfgs
max_steps: 60
reference: {spp: 256, seed: 11}
views:
  train:
    - {origin: [278, 273, -800], target: [278, 273, -799]}
  held_out:
    - {origin: [420, 330, -700], target: [250, 230, 300]}
