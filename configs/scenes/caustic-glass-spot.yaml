# pbrt-v3's caustic-glass scene (data:caustics/pbrt-v3_caustic-glass/f16-9a.pbrt, pbrt-v3 book
# figure 16.9) with the file's own light: the spot light from [0 5 9] to [-5 2.75 0], pbrt-v3's
# default cone (coneangle 30, conedelta 5: full intensity within 25 degrees of the axis, zero
# beyond 30) and "blackbody I" [5500 125]: pbrt-v3's
# blackbody normalised to a spectral peak of 1, times 125, as sRGB-linear RGB (computed with
# Mitsuba 3's CIE 1931 fit: X, Y, Z = 0.9548, 0.9795, 0.9378). A spot light is a delta light:
# the camera never sees it, and a path tracer with next-event estimation cannot sample the
# caustic (light -> glass -> floor -> camera: the path's last vertex before the light is on
# glass, where no shadow ray can connect); only light tracing / photon mapping renders it.
# Same geometry, camera and image aspect as the file. What differs from it:
# * between 25 and 30 degrees the intensity falls linearly in the angle (Mitsuba 3's spot, so
#   that Mitsuba renders the same scene in the equal-time study), not as pbrt-v3's
#   ((cos - cos 30) / (cos 25 - cos 30))^4 (falloff: pbrt-v3 gives that);
# * no infinite (environment) light (L = 0.1 in the file): the floor outside the cone is black;
# * the floor's "uber" material (Kd 0.64, Ks 0.1 glossy coat, roughness 0.01) is diffuse 0.64;
# * resolution 700x1000 scaled down (same aspect); pbrt's Film "scale" 1.5 is not applied.
# So pbrt's reference render (f16-9a_reference.exr) is not this scene's ground truth; the
# experiment (experiments/caustic_time.py, configs/experiments/caustic-time-spot.yaml) uses a
# long jaxray SPPM render of this description.
description: pbrt-v3 caustic-glass with its spot light (the textbook photon-mapping case)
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
shapes:
  - {name: glass, type: mesh, file: "data:caustics/pbrt-v3_caustic-glass/geometry/mesh_00001.ply", material: glass}
  - {name: floor, type: mesh, file: "data:caustics/pbrt-v3_caustic-glass/geometry/mesh_00002.ply", material: floor}
lights:
  - type: spot
    position: [0, 5, 9]
    target: [-5, 2.75, 0]
    intensity: [140.11, 118.89, 105.61]
    cutoff_angle: 30
    beam_width: 25
    falloff: linear
