# expect: missing_material.yaml:10: shapes[2].material: 'wite' is not defined; did you mean 'white'?
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
  red: {reflectance: [0.8, 0.1, 0.1]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
  - {type: cube, material: red}
  - type: sphere
    material: wite
