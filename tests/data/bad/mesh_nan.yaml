# expect: mesh_nan.yaml:7: shapes[0].file
# expect: vertices are NaN or infinite (first: vertex 1
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/nan.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
