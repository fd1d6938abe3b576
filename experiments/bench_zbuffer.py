"""Primary visibility by rasterisation (z-buffer) against ray casting: time per frame of the depth
/ primitive-id buffers, and how many pixels agree.

Both produce the same buffers (``tests/test_zbuffer.py``): the rasteriser loops over triangles
(bounding-box tiles of ``--block`` pixels), the ray caster traverses the scene's BVH (persistent
lanes) for one ray per pixel centre. Times are the median of ``--repeat`` runs after compilation;
the ratio is measured in one run, on one machine.

    python experiments/bench_zbuffer.py --out results/zbuffer.json --res 128
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from _machine import cpu_info

import jaxray
from jaxray.accel import intersect
from jaxray.data import has_data
from jaxray.integrators.zbuffer import pixel_rays, rasterize
from jaxray.io import write_json
from jaxray.scene.arrays import scene_arrays

CENTRE = (0.5, 0.5)


def _timed(fn, arrays, repeat):
    t0 = time.perf_counter()
    compiled = jax.jit(fn).lower(arrays).compile()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(arrays))
        times.append(time.perf_counter() - t0)
    return out, compile_s, float(np.median(times))


def bench(name: str, res: int, block: int, repeat: int) -> dict:
    scene = jaxray.load_scene(name)
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=res, height=res))
    arrays, stats = scene_arrays(scene)
    centre = jnp.asarray(CENTRE, jnp.float32)

    def raster(a):
        o, d, tmax = pixel_rays(a, centre)
        return rasterize(a, o, d, tmax, centre, block=block)

    def cast(a):
        o, d, tmax = pixel_rays(a, centre)
        return intersect(a.accel, o, d, tmax)

    hz, cz, tz = _timed(raster, arrays, repeat)
    hr, cr, tr = _timed(cast, arrays, repeat)
    agree = float(np.mean(np.asarray(hz.prim) == np.asarray(hr.prim)))
    row = {
        "scene": name,
        "triangles": stats["num_triangles"],
        "resolution": res,
        "block": block,
        "zbuffer_s": tz,
        "raycast_s": tr,
        "zbuffer_compile_s": cz,
        "raycast_compile_s": cr,
        "zbuffer_over_raycast": tz / tr,
        "prim_agreement": agree,
    }
    print(f"{name:14s} {stats['num_triangles']:7d} tris {res}^2: zbuffer {tz * 1e3:8.2f} ms, "
          f"raycast {tr * 1e3:8.2f} ms, ratio {tz / tr:6.2f}, agree {agree:.4f}")
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/zbuffer.json"))
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--block", type=int, default=8)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--scenes", nargs="*", default=["cornell-box", "bunny-in-box"])
    args = ap.parse_args(argv)
    rows = []
    for name in args.scenes:
        if name != "cornell-box" and not has_data():
            print(f"{name}: skipped (needs the data folder, JAXRAY_DATA)")
            continue
        rows.append(bench(name, args.res, args.block, args.repeat))
    write_json(args.out, {"rows": rows, "machine": cpu_info(), "devices": [str(d) for d in jax.devices()],
                          "jax": jax.__version__})
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
