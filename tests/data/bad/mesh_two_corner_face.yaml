# expect: mesh_two_corner_face.yaml:7: shapes[0].file
# expect: two_corner_face.obj:4: face with 2 corners; expected a polygon with at least 3
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/two_corner_face.obj
    material: white
    emitter: {radiance: [1, 1, 1]}
