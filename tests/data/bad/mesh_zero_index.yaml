# expect: mesh_zero_index.yaml:7: shapes[0].file
# expect: zero_index.obj:4: face index 0; OBJ indices start at 1
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/zero_index.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
