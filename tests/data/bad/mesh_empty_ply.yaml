# expect: mesh_empty_ply.yaml:7: shapes[0].file
# expect: mesh is empty (no faces)
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/empty.ply
    material: white
    emitter: {radiance: [1, 1, 1]}
