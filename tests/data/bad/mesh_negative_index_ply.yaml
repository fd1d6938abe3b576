# expect: mesh_negative_index_ply.yaml:7: shapes[0].file
# expect: face 0 = [0, -1, 2] has an index out of range
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/negative_index.ply
    material: white
    emitter: {radiance: [1, 1, 1]}
