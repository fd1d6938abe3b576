"""CPU time per path-traced sample, jaxray against Mitsuba 3 (llvm_ad_rgb), one pinned thread each.

Wall-clock throughput is meaningless on a loaded machine; the CPU time of one single-threaded
process is not. The script pins itself to one core (the last it may use) with XLA's
multi-threading off and one host device, before JAX starts (settings given in the environment
win):

    python experiments/bench_path_cpu.py --out results/path_cpu.json --res 256 --spp 2

For each scene (``cbox``: ``cornell/mitsuba3_cbox/cbox-rgb.xml`` with the brute-force accel;
``bunny-<material>``: ``configs/scenes/bunny-in-box.yaml`` with the materials of
``bench_materials.py``) it times one compiled jaxray pass (``time.process_time``, best of
``--reps``) and one Mitsuba render of the same scene with one Dr.Jit thread (after a warm-up that
compiles its kernel), and reports CPU microseconds per sample and their ratio. jaxray's compile
time (wall and CPU) is reported apart.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false")
os.environ.setdefault("JAXRAY_HOST_DEVICES", "1")
if hasattr(os, "sched_setaffinity"):
    os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})

import jax
from _machine import cpu_info
from _peers import import_mitsuba
from bench_materials import MATERIALS

import jaxray
from jaxray.data import data_path
from jaxray.interop import to_mitsuba
from jaxray.io import write_json
from jaxray.render import _build_pass, make_integrator
from jaxray.scene.arrays import scene_arrays


def jaxray_cpu_us(scene, spp: int, reps: int) -> tuple[float, float, float]:
    """(CPU us per sample, compile wall s, compile CPU s) of one pass of ``spp`` samples per
    pixel."""
    arrays, _ = scene_arrays(scene)
    step = _build_pass(make_integrator(scene), arrays, spp, None)
    key = jax.random.key(0)
    t0, c0 = time.perf_counter(), time.process_time()
    compiled = step.lower(arrays, key).compile()
    compile_s, compile_cpu_s = time.perf_counter() - t0, time.process_time() - c0
    jax.block_until_ready(compiled(arrays, key))
    best = float("inf")
    for i in range(reps):
        t = time.process_time()
        jax.block_until_ready(compiled(arrays, jax.random.fold_in(key, i + 1)))
        best = min(best, time.process_time() - t)
    n = scene.camera.width * scene.camera.height * spp
    return best / n * 1e6, compile_s, compile_cpu_s


def mitsuba_cpu_us(mi, mscene, n_pixels: int, spp: int, reps: int) -> float:
    mi.render(mscene, spp=spp, seed=1000).numpy()  # warm-up: traces and compiles the kernel
    best = float("inf")
    for i in range(reps):
        t = time.process_time()
        mi.render(mscene, spp=spp, seed=i).numpy()
        best = min(best, time.process_time() - t)
    return best / (n_pixels * spp) * 1e6


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/path_cpu.json"))
    ap.add_argument("--res", type=int, default=64)
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--max-depth", type=int, default=6)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--scenes", nargs="+", default=["cbox", "bunny-diffuse", "bunny-glass"],
                    choices=["cbox"] + [f"bunny-{m}" for m in MATERIALS])
    args = ap.parse_args(argv)

    mi = import_mitsuba()
    import drjit as dr

    dr.set_thread_count(1)
    rows = []
    for name in args.scenes:
        if name == "cbox":
            xml = data_path("cornell", "mitsuba3_cbox", "cbox-rgb.xml")
            scene = jaxray.load_scene(xml).replace(accel="brute")
            mscene = mi.load_file(str(xml), res=args.res, spp=args.spp, max_depth=args.max_depth)
        else:
            scene = jaxray.load_scene("bunny-in-box")
            scene = scene.replace(
                materials={**scene.materials, "bunny": MATERIALS[name.split("-", 1)[1]]})
        scene = scene.replace(
            camera=dataclasses.replace(scene.camera, width=args.res, height=args.res),
            integrator=dataclasses.replace(scene.integrator, max_depth=args.max_depth),
        )
        if name != "cbox":
            d, unsupported = to_mitsuba(scene)
            if unsupported:
                print(f"{name}: not exported exactly: {unsupported}", file=sys.stderr)
                return 2
            mscene = mi.load_dict(d)
        j_us, compile_s, compile_cpu_s = jaxray_cpu_us(scene, args.spp, args.reps)
        m_us = mitsuba_cpu_us(mi, mscene, args.res * args.res, args.spp, args.reps)
        row = {"scene": name, "res": args.res, "spp": args.spp, "max_depth": args.max_depth,
               "jaxray_cpu_us_per_sample": j_us, "mitsuba_cpu_us_per_sample": m_us,
               "speed_ratio": m_us / j_us, "jaxray_compile_s": compile_s,
               "jaxray_compile_cpu_s": compile_cpu_s}
        print(f"{name}: jaxray {j_us:.3f} us/sample (compile {compile_s:.1f} s wall, "
              f"{compile_cpu_s:.1f} s CPU), mitsuba "
              f"{m_us:.3f} us/sample, ratio jaxray/mitsuba speed {m_us / j_us:.3f}", flush=True)
        rows.append(row)
    write_json(args.out, {"rows": rows, "machine": cpu_info(), "jax": jax.__version__, "mitsuba": mi.__version__,
                          "timing": "process CPU time, best of reps, one thread"})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
