# expect: spp_zero.yaml:2: spp: is 0; expected a positive number of samples per pixel
spp: 0
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
