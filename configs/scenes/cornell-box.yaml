# The measured Cornell box: the same scene as the built-in `cornell-box`
# (jaxray/scene/builtin.py), i.e. Mitsuba 3's cbox-rgb.xml in millimetres, written out in the
# jaxray YAML scene format (docs/scene-format.md). Needs no file: the meshes are inline; every
# quad of meshes/cbox_*.obj is split as a fan (0 1 2, 0 2 3), as Mitsuba's OBJ loader does.
description: Cornell box (Mitsuba 3 cbox-rgb), RGB reflectances, one area light
spp: 64
accel: auto
integrator: {type: path, max_depth: 6, rr_depth: 5, spp_per_pass: 4}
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
  box: {type: diffuse, reflectance: [0.45, 0.3, 0.9], two_sided: false}
  white: {type: diffuse, reflectance: [0.885809, 0.698859, 0.666422], two_sided: false}
  red: {type: diffuse, reflectance: [0.570068, 0.0430135, 0.0443706], two_sided: false}
  green: {type: diffuse, reflectance: [0.105421, 0.37798, 0.076425], two_sided: false}
  light: {type: diffuse, reflectance: [0.936461, 0.740433, 0.705267], two_sided: false}
shapes:
  - name: cbox_luminaire
    type: mesh
    material: light
    emitter: {radiance: [18.387, 10.9873, 2.75357]}
    to_world: [{translate: [0, -0.5, 0]}]  # as in Mitsuba's fragments/shapes.xml
    vertices:
      - [343, 548.8, 227]
      - [343, 548.8, 332]
      - [213, 548.8, 332]
      - [213, 548.8, 227]
    faces: [[0, 1, 2], [0, 2, 3]]
  - name: cbox_floor
    type: mesh
    material: white
    vertices:
      - [552.8, 0, 0]
      - [0, 0, 0]
      - [0, 0, 559.2]
      - [549.6, 0, 559.2]
    faces: [[0, 1, 2], [0, 2, 3]]
  - name: cbox_ceiling
    type: mesh
    material: white
    vertices:
      - [556, 548.8, 0]
      - [556, 548.8, 559.2]
      - [0, 548.8, 559.2]
      - [0, 548.8, 0]
      - [213, 548.8, 227]
      - [213, 548.8, 332]
      - [343, 548.8, 332]
      - [343, 548.8, 227]
    faces: [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]]
  - name: cbox_back
    type: mesh
    material: white
    vertices:
      - [549.6, 0, 559.2]
      - [0, 0, 559.2]
      - [0, 548.8, 559.2]
      - [556, 548.8, 559.2]
    faces: [[0, 1, 2], [0, 2, 3]]
  - name: cbox_greenwall
    type: mesh
    material: green
    vertices:
      - [0, 0, 559.2]
      - [0, 0, 0]
      - [0, 548.8, 0]
      - [0, 548.8, 559.2]
    faces: [[0, 1, 2], [0, 2, 3]]
  - name: cbox_redwall
    type: mesh
    material: red
    vertices:
      - [552.8, 0, 0]
      - [549.6, 0, 559.2]
      - [556, 548.8, 559.2]
      - [556, 548.8, 0]
    faces: [[0, 1, 2], [0, 2, 3]]
  - name: cbox_smallbox
    type: mesh
    material: box
    vertices:
      - [130, 165, 65]
      - [82, 165, 225]
      - [240, 165, 272]
      - [290, 165, 114]
      - [290, 0, 114]
      - [290, 165, 114]
      - [240, 165, 272]
      - [240, 0, 272]
      - [130, 0, 65]
      - [130, 165, 65]
      - [290, 165, 114]
      - [290, 0, 114]
      - [82, 0, 225]
      - [82, 165, 225]
      - [130, 165, 65]
      - [130, 0, 65]
      - [240, 0, 272]
      - [240, 165, 272]
      - [82, 165, 225]
      - [82, 0, 225]
      - [290, 0, 114]
      - [240, 0, 272]
      - [82, 0, 225]
      - [130, 0, 65]
    faces: [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10], [8, 10, 11], [12, 13, 14], [12, 14, 15], [16, 17, 18], [16, 18, 19], [20, 21, 22], [20, 22, 23]]
  - name: cbox_largebox
    type: mesh
    material: box
    vertices:
      - [423, 330, 247]
      - [265, 330, 296]
      - [314, 330, 456]
      - [472, 330, 406]
      - [423, 0, 247]
      - [423, 330, 247]
      - [472, 330, 406]
      - [472, 0, 406]
      - [472, 0, 406]
      - [472, 330, 406]
      - [314, 330, 456]
      - [314, 0, 456]
      - [314, 0, 456]
      - [314, 330, 456]
      - [265, 330, 296]
      - [265, 0, 296]
      - [265, 0, 296]
      - [265, 330, 296]
      - [423, 330, 247]
      - [423, 0, 247]
      - [472, 0, 406]
      - [314, 0, 456]
      - [265, 0, 296]
      - [423, 0, 247]
    faces: [[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7], [8, 9, 10], [8, 10, 11], [12, 13, 14], [12, 14, 15], [16, 17, 18], [16, 18, 19], [20, 21, 22], [20, 22, 23]]
