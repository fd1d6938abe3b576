# expect: mesh_quad_ply.yaml:7: shapes[0].file
# expect: non-triangle faces; expected triangles only
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/quad.ply
    material: white
    emitter: {radiance: [1, 1, 1]}
