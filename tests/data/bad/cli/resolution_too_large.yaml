# Loads (every value is valid on its own); the render's buffers cannot fit: the CLI must fail up
# front with the estimate. Checked through the CLI only (tests/test_bad_input.py).
# expect: 200000x200000 needs about
camera: {origin: [0, 0, -5], target: [0, 0, 0], width: 200000, height: 200000}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
