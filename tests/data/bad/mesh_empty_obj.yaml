# expect: mesh_empty_obj.yaml:7: shapes[0].file
# expect: mesh is empty (3 vertices, no faces)
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/empty.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
