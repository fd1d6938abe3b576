# expect: shapes[0].to_world
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}, to_world: [{scale: 0}]}
