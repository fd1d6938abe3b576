# expect: unknown_key_top.yaml:5: shape: unknown key 'shape'; did you mean 'shapes'?
camera: {origin: [0, 0, -5], target: [0, 0, 0], fov: 45, width: 16, height: 16}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shape:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
