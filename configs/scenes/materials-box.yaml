# The thesis's Fig 4.28 scene: three Stanford dragons (dragon_vrip_res3, 47,794 triangles each,
# from the data folder) in the measured Cornell box (Mitsuba cbox walls and light, see
# bunny-in-box.yaml): glass (smooth dielectric), rough gold (GGX microfacet conductor with gold's
# complex IOR: the "non-Lambertian" gold) and a Lambertian gold-coloured diffuse dragon.
# Rendered by configs/experiments/materials.yaml (experiments/figures.py).
description: glass, rough-gold and diffuse-gold dragons in the Cornell box (Fig 4.28)
spp: 256
accel: bvh
integrator: {type: path, max_depth: 8, rr_depth: 5, spp_per_pass: 8}
camera:
  type: perspective
  origin: [278, 273, -800]
  target: [278, 273, -799]
  up: [0, 1, 0]
  fov: 39.3077
  fov_axis: smaller
  width: 256
  height: 256
  near_clip: 10
  far_clip: 2800
materials:
  white: {type: diffuse, reflectance: [0.885809, 0.698859, 0.666422]}
  red: {type: diffuse, reflectance: [0.570068, 0.0430135, 0.0443706]}
  green: {type: diffuse, reflectance: [0.105421, 0.37798, 0.076425]}
  light: {type: diffuse, reflectance: [0.936461, 0.740433, 0.705267]}
  glass: {type: dielectric, eta: 1.5}
  rough_gold: {type: roughconductor, material: Au, distribution: ggx, alpha: 0.25}
  diffuse_gold: {type: diffuse, reflectance: [0.85, 0.62, 0.22]}
shapes:
  - name: luminaire
    type: mesh
    file: data:cornell/mitsuba3_cbox/meshes/cbox_luminaire.obj
    material: light
    emitter: {radiance: [18.387, 10.9873, 2.75357]}
    to_world: [{translate: [0, -0.5, 0]}]
  - {name: floor, type: mesh, file: "data:cornell/mitsuba3_cbox/meshes/cbox_floor.obj", material: white}
  - {name: ceiling, type: mesh, file: "data:cornell/mitsuba3_cbox/meshes/cbox_ceiling.obj", material: white}
  - {name: back, type: mesh, file: "data:cornell/mitsuba3_cbox/meshes/cbox_back.obj", material: white}
  - {name: greenwall, type: mesh, file: "data:cornell/mitsuba3_cbox/meshes/cbox_greenwall.obj", material: green}
  - {name: redwall, type: mesh, file: "data:cornell/mitsuba3_cbox/meshes/cbox_redwall.obj", material: red}
  # model: width 0.20 (x), height 0.144 (y from 0.0528): scale 1100 -> 224 mm wide, 158 mm high,
  # turned towards the camera, standing on the floor (y = -0.0528 * 1100 = -58.1) left to right.
  - name: dragon_glass
    type: mesh
    file: data:stanford/dragon_vrip_res3.ply
    material: glass
    to_world: [{scale: 1100}, {rotate: {axis: [0, 1, 0], angle: 160}}, {translate: [125, -58.1, 220]}]
  - name: dragon_rough_gold
    type: mesh
    file: data:stanford/dragon_vrip_res3.ply
    material: rough_gold
    to_world: [{scale: 1100}, {rotate: {axis: [0, 1, 0], angle: 160}}, {translate: [278, -58.1, 360]}]
  - name: dragon_diffuse_gold
    type: mesh
    file: data:stanford/dragon_vrip_res3.ply
    material: diffuse_gold
    to_world: [{scale: 1100}, {rotate: {axis: [0, 1, 0], angle: 160}}, {translate: [431, -58.1, 220]}]
