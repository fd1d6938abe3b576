# A glass sphere (smooth dielectric, eta 1.5) on a diffuse floor under a small area light: the
# light focused through the sphere makes a bright caustic on the floor, the classic case where
# photon mapping beats path tracing (paths must find the small light through the glass by chance).
description: glass sphere caustic on a diffuse plane, small area light
spp: 64
accel: bvh
integrator: {type: sppm, max_depth: 8, spp_per_pass: 4}
camera:
  type: perspective
  origin: [0, 4.5, -5.5]
  target: [0, 0.6, 0]
  up: [0, 1, 0]
  fov: 40
  fov_axis: x
  width: 128
  height: 128
  near_clip: 0.01
  far_clip: 100
materials:
  floor: {type: diffuse, reflectance: [0.7, 0.7, 0.7]}
  glass: {type: dielectric, int_ior: 1.5, ext_ior: 1.0}
  lamp: {type: diffuse, reflectance: [0, 0, 0]}
shapes:
  - name: floor
    type: rectangle
    material: floor
    to_world:
      - scale: 4
      - rotate: {axis: [1, 0, 0], angle: -90}   # front (+z) now faces +y
  - {name: ball, type: sphere, center: [0, 1, 0], radius: 1, subdivisions: 4, material: glass}
  - name: lamp
    type: rectangle
    material: lamp
    emitter: {radiance: [400, 400, 400]}
    to_world:
      - scale: 0.15
      - rotate: {axis: [1, 0, 0], angle: 90}    # front faces -y, down
      - translate: [0.6, 5, 0.4]
