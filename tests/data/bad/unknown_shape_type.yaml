# expect: shapes[0].type: 'obj' is not supported
# expect: expected one of mesh, rectangle, cube, sphere
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: obj, file: x.obj, material: white, emitter: {radiance: [1, 1, 1]}}
