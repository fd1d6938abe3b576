# expect: mesh_missing.yaml:7: shapes[0].file
# expect: meshes/does_not_exist.obj does not exist
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/does_not_exist.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
