# expect: mesh_wrong_extension.yaml:7: shapes[0].file
# expect: has extension '.txt'; expected one of
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/not_a_mesh.txt
    material: white
    emitter: {radiance: [1, 1, 1]}
