# expect: wrong_type_vector.yaml:3: camera.origin: expected a list of 3 numbers, got 'abc'
camera:
  origin: abc
  target: [0, 0, 0]
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
