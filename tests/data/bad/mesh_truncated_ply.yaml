# expect: mesh_truncated_ply.yaml:7: shapes[0].file
# expect: truncated.ply: cannot read as PLY mesh
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials: {white: {reflectance: [0.8, 0.8, 0.8]}}
shapes:
  - type: mesh
    file: meshes/truncated.ply
    material: white
    emitter: {radiance: [1, 1, 1]}
