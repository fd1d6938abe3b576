# expect: mesh_negative_index_obj.yaml:7: shapes[0].file
# expect: negative_index.obj:4: face index -4 refers to vertex 0
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/negative_index.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
