# expect: shapes[0]: face 0 = [0, -1, 2] has an index out of range; expected 0 <= index < 3
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - type: mesh
    material: white
    emitter: {radiance: [1, 1, 1]}
    vertices: [[0, 0, 0], [1, 0, 0], [1, 1, 0]]
    faces: [[0, -1, 2]]
