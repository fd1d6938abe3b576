# The thesis's Fig 4.29 scene: a glass Stanford dragon (dragon_vrip_res3, 47,794 triangles, from
# the data folder: `data:` prefix, see docs/scene-format.md) standing on a diffuse floor in front of
# a plane mirror, lit by one rectangular area light. Rendered by the Whitted integrator at
# recursion depths 2, 3, 4 by configs/experiments/recursion.yaml (experiments/figures.py).
description: glass dragon in front of a mirror (Fig 4.29)
spp: 16
accel: bvh
integrator: {type: whitted, max_depth: 4, spp_per_pass: 4}
camera:
  type: perspective
  origin: [0.6, 1.5, -4.2]
  target: [0, 0.75, 0.6]
  up: [0, 1, 0]
  fov: 40
  width: 256
  height: 256
  near_clip: 0.01
  far_clip: 100
materials:
  floor: {type: diffuse, reflectance: [0.75, 0.72, 0.68]}
  mirror: {type: mirror, reflectance: 0.92}
  glass: {type: dielectric, eta: 1.5}
  backdrop: {type: diffuse, reflectance: [0.3, 0.45, 0.7]}
  lamp: {type: diffuse, reflectance: 0.0}
shapes:
  - name: floor
    type: rectangle
    material: floor
    to_world:
      - scale: 12
      - rotate: {axis: [1, 0, 0], angle: -90}   # front +z -> +y
  - name: mirror
    type: rectangle
    material: mirror
    to_world:
      - scale: [3, 1.6, 1]
      - rotate: {axis: [0, 1, 0], angle: 180}   # front +z -> -z, towards the camera
      - translate: [0, 1.6, 1.4]
  - name: dragon
    type: mesh
    file: data:stanford/dragon_vrip_res3.ply
    material: glass
    # model units: width 0.20, height 0.144 (y from 0.0528): scale to 2.4 wide, stand on y = 0
    to_world:
      - scale: 12
      - rotate: {axis: [0, 1, 0], angle: 200}
      - translate: [0, -0.633, 0.2]
  # a backdrop behind the camera, for the mirror to show
  - name: backdrop
    type: rectangle
    material: backdrop
    to_world:
      - scale: [8, 4, 1]
      - translate: [0, 4, -7]
  - name: lamp
    type: rectangle
    material: lamp
    emitter: {radiance: 8}
    to_world:
      - scale: [1.5, 1.0, 1]
      - rotate: {axis: [1, 0, 0], angle: 90}    # front +z -> -y, down
      - translate: [-0.5, 4.5, -2.0]
