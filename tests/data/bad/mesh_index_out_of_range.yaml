# expect: mesh_index_out_of_range.yaml:7: shapes[0].file
# expect: index_out_of_range.obj:5: face index 5 refers to vertex 5, but only 3 vertices
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/index_out_of_range.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
