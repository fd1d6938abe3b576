# expect: shapes[0]: every face is degenerate (zero area)
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - type: mesh
    material: white
    emitter: {radiance: [1, 1, 1]}
    repair: true
    vertices: [[0, 0, 0], [1, 0, 0], [2, 0, 0]]
    faces: [[0, 1, 2], [0, 0, 1]]
