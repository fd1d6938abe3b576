"""Spatial-subdivision structures (kd-tree, octree, BSP) against the binary BVH on one mesh.

    python experiments/bench_spatial.py --out results/ [--mesh stanford/bunny_bun_zipper.ply]

Per structure, in one run and on the same rays: host build time, node/leaf counts, references per
triangle, bytes and bytes/triangle, closest-hit throughput (Mrays/s, compile excluded) for coherent
pinhole rays and random rays (origins in the bounding sphere, random directions), any-hit
throughput for shadow rays, and the ratios to ``bvh``; agreement with the BVH on every ray
(identical face ids and t). Rays are split over all host devices (``intersect_sharded``) for every
structure alike. Writes ``<out>/bench_spatial.json``; timings on a loaded machine are noisy: compare
the ratios.
"""

import argparse
import json
import os
import pathlib
import platform
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp
import trimesh
from _machine import cpu_info

import jaxray  # noqa: F401  (sets up host devices before JAX initialises)
from jaxray.accel import build_accel, intersect_sharded, occluded_sharded
from jaxray.data import data_path
from jaxray.io import atomic_path

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from _common import benchmark_rays


def best_time(fn, *args, reps):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, max(first - best, 0.0), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results", help="output folder")
    ap.add_argument(
        "--mesh", default="stanford/bunny_bun_zipper.ply", help="path in the data folder"
    )
    ap.add_argument("--kinds", default="bvh,kdtree,octree,bsp")
    ap.add_argument("--width", type=int, default=512, help="coherent rays: width x width")
    ap.add_argument("--random-rays", type=int, default=262144)
    ap.add_argument("--lanes", type=int, default=2048)
    ap.add_argument("--reps", type=int, default=3)
    args = ap.parse_args(argv)

    path = data_path(*args.mesh.split("/"))
    if not path.exists():
        sys.exit(f"bench_spatial: mesh {path} not found (set JAXRAY_DATA to the data folder)")
    m = trimesh.load(path, process=False)
    V, F = np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int64)
    rays = benchmark_rays(V, args.width, args.random_rays)
    f_int, f_occ = jax.jit(intersect_sharded), jax.jit(occluded_sharded)
    res = {
        "mesh": {"path": str(path), "n_triangles": len(F)},
        "machine": {
            **cpu_info(),
            "jax_devices": [str(d) for d in jax.devices()],
            "jax": jax.__version__,
            "platform": platform.platform(),
            "load_avg_at_start": list(os.getloadavg()),
        },
        "settings": vars(args),
        "structures": {},
    }
    ref = {}
    for kind in args.kinds.split(","):
        t0 = time.perf_counter()
        acc = build_accel(V, F, kind=kind, lanes=args.lanes)
        build_s = time.perf_counter() - t0
        st = dict(acc.stats)
        row = {
            "build_s": build_s,
            "nbytes": int(acc.nbytes),
            "bytes_per_triangle": acc.nbytes / len(F),
            "stats": {k: v for k, v in st.items() if isinstance(v, (int, float, str))},
        }
        for name in ("coherent", "incoherent"):
            o, d = (jnp.asarray(x) for x in rays[name])
            s, comp, h = best_time(f_int, acc, o, d, reps=args.reps)
            t, p = np.asarray(h.t), np.asarray(h.prim)
            row[name] = {
                "s": s,
                "compile_s": comp,
                "mrays_s": len(o) / s / 1e6,
                "hit_fraction": float(np.mean(p >= 0)),
            }
            if kind == "bvh":
                ref[name] = (t, p)
            elif name in ref:
                rt, rp = ref[name]
                row[name]["prim_agree_with_bvh"] = float(np.mean(p == rp))
                both = np.isfinite(t) & np.isfinite(rt)
                row[name]["max_rel_t_diff_vs_bvh"] = float(
                    (np.abs(t[both] - rt[both]) / rt[both]).max() if both.any() else 0.0
                )
        o, d, tm = (jnp.asarray(x) for x in rays["shadow"])
        s, comp, occ = best_time(f_occ, acc, o, d, tm, reps=args.reps)
        occ = np.asarray(occ)
        row["shadow"] = {
            "s": s,
            "compile_s": comp,
            "mrays_s": len(o) / s / 1e6,
            "occluded_fraction": float(occ.mean()),
        }
        if kind == "bvh":
            ref["shadow"] = occ
        elif "shadow" in ref:
            row["shadow"]["agree_with_bvh"] = float(np.mean(occ == ref["shadow"]))
        res["structures"][kind] = row
        print(
            f"{kind:8s} build {build_s:7.2f} s  {row['bytes_per_triangle']:7.1f} B/tri  "
            + "  ".join(
                f"{n} {row[n]['mrays_s']:.3f} Mrays/s" for n in ("coherent", "incoherent", "shadow")
            ),
            flush=True,
        )
        del acc
    if "bvh" in res["structures"]:
        b = res["structures"]["bvh"]
        for row in res["structures"].values():
            row["ratio_vs_bvh"] = {
                n: row[n]["mrays_s"] / b[n]["mrays_s"] for n in ("coherent", "incoherent", "shadow")
            }
            row["ratio_vs_bvh"]["build"] = row["build_s"] / b["build_s"]
            row["ratio_vs_bvh"]["bytes"] = row["nbytes"] / b["nbytes"]
    out = pathlib.Path(args.out) / "bench_spatial.json"
    with atomic_path(out) as tmp:
        tmp.write_text(json.dumps(res, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
