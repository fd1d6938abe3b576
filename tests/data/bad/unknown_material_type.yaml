# expect: unknown_material_type.yaml:4: materials.white.type: unknown material type 'difuse'; did you mean 'diffuse'?
camera: {origin: [0, 0, -5], target: [0, 0, 0]}
materials:
  white: {type: difuse, reflectance: [0.8, 0.8, 0.8]}
shapes:
  - {type: rectangle, material: white, emitter: {radiance: [1, 1, 1]}}
