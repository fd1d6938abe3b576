# expect: shapes[0].file
# expect: is not a regular file
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - {type: mesh, file: meshes, material: white, emitter: {radiance: [1, 1, 1]}}
