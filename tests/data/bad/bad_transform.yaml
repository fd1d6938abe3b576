# expect: shapes[0].to_world[1]: unknown transform 'rotat'; did you mean 'rotate'?
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - type: rectangle
    material: white
    emitter: {radiance: [1, 1, 1]}
    to_world:
      - translate: [0, 0, 1]
      - rotat: {axis: [0, 1, 0], angle: 30}
