# expect: camera.width: is -16
camera: {origin: [0, 0, -5], target: [0, 0, 0], width: -16}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
