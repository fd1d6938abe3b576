# expect: materials.white.reflectance: is [1.5, 0.5, 0.5]; expected every component <= 1
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [1.5, 0.5, 0.5]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
