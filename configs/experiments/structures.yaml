# Acceleration-structures study (experiments/structures.py; docs/structures.md).
#
#   python experiments/structures.py --out results/structures --quick   # `quick:`, a few minutes
#   python experiments/structures.py --out results/structures           # this config, minutes
#   python experiments/structures.py --out results/structures --full    # the big sweep (`full:`)
#
# Every (mesh, structure) cell is written to rows/<key>.json as it finishes; rerunning skips
# finished cells (the key hashes everything that determines the cell).
# Meshes come from the data folder (jaxray.data: $JAXRAY_DATA or ../shared/data); a missing file
# is skipped and named in the output. `subdivided:` entries are REAL meshes refined by 1-to-4
# midpoint subdivision (trimesh.remesh.subdivide) until they reach `target_triangles`: more
# triangles, same shape (flat-faced: each original triangle becomes 4^k coplanar ones).
description: build time, memory, traversal throughput, render time and oracle agreement per structure
meshes:
  - {name: bunny-lowres, file: stanford/bunny_npm_lowres.ply}
  - {name: bunny, file: stanford/bunny_bun_zipper.ply}
subdivided:
  - {base: bunny-lowres, target_triangles: 50000}
# every registered structure (jaxray.accel.ACCEL_KINDS but the "auto" selector), or a list
accels: all
# build options per kind, e.g. {bvh: {leaf_size: 4}, hbvh: {sphere: tight, cost_model: lanes}}
accel_options: {}
# extra rows: a name, the kind it builds, and its options (variants of one structure)
variants:
  - {name: hbvh-lanes, kind: hbvh, options: {cost_model: lanes}}
  - {name: hbvh-box-spheres, kind: hbvh, options: {sphere: box}}
# cells of a kind beyond this many triangles are skipped, with the reason in their row
max_triangles: {brute: 4096}
rays:
  coherent_width: 128        # pinhole camera rays, width^2, fitted to the mesh
  incoherent: 16384          # random origins in the bounding sphere, random directions
  oracle: 512                # rays of each set checked against the brute-force oracle
  oracle_max_triangles: 2000000
  counts: 1024               # rays of each set replayed on the host for node/triangle tests
  reps: 2                    # timed repetitions (best kept; the first call compiles)
  seed: 0
render:                      # Cornell box with the model standing inside (blocks removed)
  width: 32
  height: 32
  spp: 4
  spp_per_pass: 4
  max_depth: 4
  model_height_mm: 230
adaptive:                    # quadtree adaptive sampling vs uniform on the Cornell box
  width: 32
  height: 32
  threshold: 0.004
  spp_max: 64
  spp_per_pass: 8
  min_spp: 16
  max_tile: 16
  min_tile: 2
  reference_spp: 1024
  max_depth: 6
# reference columns on the same rays (skipped, with the reason, if not installed): Mitsuba 3
# llvm_ad_rgb (its thread pool; also renders the Cornell-box frame) and Embree 4 via embreex
# (one thread, rtcIntersect1 per ray)
peers: [mitsuba, embree]
quick:                       # every code path on a small real mesh, a few minutes
  meshes:
    - {name: bunny-lowres, file: stanford/bunny_npm_lowres.ply}
  subdivided: []
  variants: []
  rays: {coherent_width: 48, incoherent: 2304, oracle: 256, oracle_max_triangles: 2000000,
         counts: 256, reps: 3, seed: 0}
  render: {width: 16, height: 16, spp: 2, spp_per_pass: 2, max_depth: 3, model_height_mm: 230}
  adaptive: {width: 16, height: 16, threshold: 0.004, spp_max: 32, spp_per_pass: 8, min_spp: 8,
             max_tile: 8, min_tile: 2, reference_spp: 256, max_depth: 4}
full:
  meshes:
    - {name: bunny, file: stanford/bunny_bun_zipper.ply}
    - {name: dragon, file: stanford/dragon_vrip_res3.ply}
    - {name: buddha, file: stanford/happy_vrip_res3.ply}
    - {name: armadillo, file: stanford/armadillo_meshlab_100k.ply}
    - {name: lucy, file: stanford/lucy_meshlab_100k.ply}
  subdivided:                # 1-to-4 steps: bunny 2x = 1.11M, buddha 3x = 4.30M, dragon 4x = 12.2M
    - {base: bunny, target_triangles: 1000000}
    - {base: buddha, target_triangles: 4000000}
    - {base: dragon, target_triangles: 10000000}
  # Memory / time budget (24 GiB, one machine). The BVHs run at every size: the 12.2M dragon's
  # bvh builds with a 4.3 GiB peak (9.5 GiB for the whole study process); hbvh on the bunny
  # subdivided 2x (1.11M): 0.6 GiB build, 21 s CPU. The spatial subdivisions duplicate
  # references and build slower (1.11M, loaded machine, RSS above the mesh): kd-tree 1.0 GiB,
  # 85 s CPU; octree 0.8 GiB, 14 s; scaled by 11x to 12.2M (and built twice, for the rays and
  # for the Cornell box) they would crowd 24 GiB and take hours, so they stop below it; the BSP
  # (5.6 references per triangle on the bunny, 310 B/tri) stops below 4.3M. Skipped cells are
  # rows with the reason.
  max_triangles: {brute: 4096, kdtree: 5000000, octree: 5000000, bsp: 2000000}
  rays:
    coherent_width: 512
    incoherent: 262144
    oracle: 2048
    oracle_max_triangles: 2000000
    counts: 4096
    reps: 3
    seed: 0
  render: {width: 128, height: 128, spp: 16, spp_per_pass: 4, max_depth: 6, model_height_mm: 230}
  adaptive:
    width: 128
    height: 128
    threshold: 0.002
    spp_max: 256
    spp_per_pass: 8
    min_spp: 16
    max_tile: 16
    min_tile: 2
    reference_spp: 4096
    max_depth: 6
