# expect: mesh_bad_number.yaml:7: shapes[0].file
# expect: bad_number.obj:2: vertex line 'v 1 0 abc'; expected 3 numbers
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/bad_number.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
