# pbrt-v3's caustic-glass scene (data:caustics/pbrt-v3_caustic-glass/f16-9a.pbrt, pbrt-v3 book
# figure 16.9): a glass blob (index 1.25, 88k triangles) on a diffuse floor, same geometry, camera
# and image aspect. Described here rather than imported: the pbrt-v3 file's spot light, infinite
# light, "uber" material, pbrt-v3 Film "image" and Integrator "sppm" are outside jaxray's pbrt-v4
# subset. What differs from the pbrt file:
# * the spot light (from [0 5 9] to [-5 2.75 0], 5500 K blackbody, scale 125) is a small one-sided
#   white area light (0.2 x 0.2) at the same place facing the same way, radiance 125 / 0.04 so its
#   on-axis intensity is the spot's; it lights the whole front hemisphere (no 30-degree cone);
# * no infinite (environment) light: the unlit floor is black;
# * the floor's "uber" material (Kd 0.64, Ks 0.1 glossy coat, roughness 0.01) is diffuse 0.64;
# * resolution 700x1000 scaled down (same aspect); pbrt's Film "scale" 1.5 is not applied.
# So pbrt's reference render (f16-9a_reference.exr) is not this scene's ground truth; the
# experiment (experiments/caustic_time.py) uses a long Mitsuba 3 render of this description.
description: pbrt-v3 caustic-glass, glass blob caustic under a small area light
spp: 64
accel: bvh
integrator: {type: sppm, max_depth: 8, spp_per_pass: 1}
camera:
  type: perspective
  # pbrt's LookAt with pbrt's image orientation (camera +x on the image's right: mirrored x).
  to_world:
    - scale: [-1, 1, 1]
    - lookat: {origin: [-5.5, 7, -5.5], target: [-4.75, 2.25, 0], up: [0, 1, 0]}
  fov: 30
  fov_axis: x        # pbrt's fov is along the shorter image axis (x for 700x1000)
  width: 70
  height: 100
  near_clip: 0.01
  far_clip: 100
materials:
  floor: {type: diffuse, reflectance: [0.64, 0.64, 0.64], two_sided: true}
  glass: {type: dielectric, int_ior: 1.25, ext_ior: 1.0}
  lamp: {type: diffuse, reflectance: [0, 0, 0]}
shapes:
  - {name: glass, type: mesh, file: "data:caustics/pbrt-v3_caustic-glass/geometry/mesh_00001.ply", material: glass}
  - {name: floor, type: mesh, file: "data:caustics/pbrt-v3_caustic-glass/geometry/mesh_00002.ply", material: floor}
  - name: lamp
    type: rectangle
    material: lamp
    emitter: {radiance: [3125, 3125, 3125]}
    to_world:
      - scale: 0.1
      - lookat: {origin: [0, 5, 9], target: [-5, 2.75, 0], up: [0, 1, 0]}
