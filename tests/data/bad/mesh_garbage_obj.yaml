# expect: mesh_garbage_obj.yaml:7: shapes[0].file
# expect: garbage.obj: not a text OBJ file
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/garbage.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
