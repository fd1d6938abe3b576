# expect: shapes[0].radius
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: sphere, radius: 0, material: white, emitter: {radiance: [1, 1, 1]}}
