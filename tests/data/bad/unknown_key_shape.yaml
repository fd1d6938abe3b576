# expect: unknown_key_shape.yaml:8: shapes[1].materail: unknown key 'materail'; did you mean 'material'?
camera: {origin: [0, 0, -5], target: [0, 0, 0], fov: 45, width: 16, height: 16}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
  - type: cube
    materail: white
