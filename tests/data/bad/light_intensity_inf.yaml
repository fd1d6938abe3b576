# expect: lights[0].intensity
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white}
lights:
  - {type: point, position: [0, 1, 0], intensity: [.inf, 1, 1]}
