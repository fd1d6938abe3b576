# expect: duplicate_key.yaml:4: malformed YAML
# expect: duplicate key 'camera' (first on line 3)
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
camera: {origin: [0, 0, -6], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
