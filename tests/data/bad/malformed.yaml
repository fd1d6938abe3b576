# expect: malformed.yaml:8: malformed YAML: while parsing a flow mapping
# expect: (the construct started on line 7)
camera: {origin: [0, 0, -5], target: [0, 0, 0], fov: 45, width: 16, height: 16}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}
    - broken
