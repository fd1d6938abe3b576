"""Multi-device speedup: the same path-traced render with 1 and with 2 host devices.

Each configuration runs in its own subprocess (``JAXRAY_HOST_DEVICES=1`` / ``=2``: the device count
is fixed when JAX starts), alternating 1, 2, 1, 2, ... ``--repeats`` times; the best render time of
each count is kept (the worker renders once to compile, then times a second render of the same
pass program). Reports samples/s for both, their ratio, and whether the two images agree.

Wall-clock ratios only mean something on an otherwise idle machine, so every trial also records
the load average before and after it, and the worker's CPU time over the timed render: CPU
microseconds per sample (the work, whatever the load), ``cpu_s / wall_s`` (the cores the render
kept busy: 2 for two perfectly parallel devices on an idle 2-core machine; under load it drops with
the share of the cores the render got) and the CPU seconds of its busiest threads (the device
threads should carry equal work). Writes ``OUT/bench_sharding.json``.

    python experiments/bench_sharding.py --res 128 --spp 64 --repeats 2 --out results
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _machine import cpu_info

ROOT = Path(__file__).resolve().parents[1]

WORKER = """
import dataclasses, json, os, sys, time
import numpy as np
import jaxray

def thread_cpu():
    tick, out = os.sysconf("SC_CLK_TCK"), {{}}
    for t in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{{t}}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            with open(f"/proc/self/task/{{t}}/comm") as f:
                out[t] = (f.read().strip(), (int(fields[11]) + int(fields[12])) / tick)
        except OSError:
            pass
    return out

scene = jaxray.load_scene({scene!r})
cam = dataclasses.replace(scene.camera, width={res}, height={res})
scene = scene.replace(camera=cam, accel={accel!r})
jaxray.render(scene, spp=scene.integrator.spp_per_pass, seed=1, progress=False)  # compiles
load = os.getloadavg()
threads0, cpu0, wall0 = thread_cpu(), time.process_time(), time.perf_counter()
result = jaxray.render(scene, spp={spp}, seed=0, progress=False)
wall, cpu, threads1 = time.perf_counter() - wall0, time.process_time() - cpu0, thread_cpu()
assert result.stats["compile_cached"], "the timed render compiled its pass"
busy = sorted(((c - threads0.get(t, ("", 0.0))[1], name) for t, (name, c) in threads1.items()),
              reverse=True)
np.save({image!r}, result.image)
json.dump(dict(result.stats, load_before=load, load_after=os.getloadavg(), cpu_s=cpu,
               wall_s=wall, busiest_threads_cpu_s=[[round(c, 3), n] for c, n in busy[:4]]),
          sys.stdout)
"""


def _child_env(devices: int) -> dict:
    env = dict(os.environ, JAXRAY_HOST_DEVICES=str(devices), PYTHONPATH=str(ROOT))
    flags = re.sub(r"--xla_force_host_platform_device_count=\d+", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = flags.strip()
    if not env["XLA_FLAGS"]:
        del env["XLA_FLAGS"]
    return env


def run_once(devices: int, args, image: Path) -> dict:
    code = WORKER.format(scene=args.scene, res=args.res, accel=args.accel, spp=args.spp,
                         image=str(image))  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", code], env=_child_env(devices),
                          capture_output=True, text=True, check=False)  # fmt: skip
    if proc.returncode != 0:
        raise SystemExit(f"worker with {devices} device(s) failed:\n{proc.stderr[-4000:]}")
    stats = json.loads(proc.stdout.strip().splitlines()[-1])
    if stats["devices"] != devices:
        raise SystemExit(f"asked for {devices} host devices, the worker had {stats['devices']}")
    return stats


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scene", default="cornell-box")
    p.add_argument("--res", type=int, default=128)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--accel", default="bvh")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", type=Path, default=ROOT / "results")
    args = p.parse_args(argv)

    import numpy as np

    from jaxray.io import write_json

    best: dict[int, dict] = {}
    trials = []
    with tempfile.TemporaryDirectory() as tmp:
        images = {}
        for rep in range(args.repeats):
            for n in (1, 2):
                img = Path(tmp) / f"image_{n}.npy"
                s = run_once(n, args, img)
                images[n] = np.load(img)
                samples = s["samples_per_s"] * s["time_s"]
                trial = {k: s[k] for k in ("time_s", "samples_per_s", "cpu_s", "wall_s",
                                           "load_before", "load_after", "busiest_threads_cpu_s",
                                           "waits", "passes")}  # fmt: skip
                trial.update(devices=n, repeat=rep, cpu_us_per_sample=s["cpu_s"] / samples * 1e6,
                             cores_busy=s["cpu_s"] / s["wall_s"])  # fmt: skip
                trials.append(trial)
                print(f"repeat {rep}: {n} device(s): {s['samples_per_s'] / 1e6:.3f} Msamples/s "
                      f"({s['time_s']:.2f} s render), {trial['cpu_us_per_sample']:.2f} CPU-us/"
                      f"sample, {trial['cores_busy']:.2f} cores busy, load "
                      f"{s['load_before'][0]:.1f} -> {s['load_after'][0]:.1f}, threads "
                      f"{s['busiest_threads_cpu_s'][:n + 1]}")  # fmt: skip
                if n not in best or s["time_s"] < best[n]["time_s"]:
                    best[n] = s
        diff = float(np.max(np.abs(images[1] - images[2])))
        scale = float(np.max(np.abs(images[1])))
    ratio = best[2]["samples_per_s"] / best[1]["samples_per_s"]
    cpu = {n: min(t["cpu_us_per_sample"] for t in trials if t["devices"] == n) for n in (1, 2)}
    result = {
        "scene": args.scene,
        "resolution": args.res,
        "spp": args.spp,
        "accel": args.accel,
        "samples_per_s": {"1": best[1]["samples_per_s"], "2": best[2]["samples_per_s"]},
        "speedup_2_over_1": ratio,
        "cpu_us_per_sample": {"1": cpu[1], "2": cpu[2]},
        "max_load_avg_1min": max(max(t["load_before"][0], t["load_after"][0]) for t in trials),
        "image_max_abs_diff": diff,
        "image_max": scale,
        "trials": trials,
        "machine": {**cpu_info(), "load_avg_1_5_15": list(os.getloadavg())},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    path = write_json(args.out / "bench_sharding.json", result)
    print(f"2 devices / 1 device: {ratio:.2f}x samples/s (CPU-us/sample {cpu[1]:.2f} vs "
          f"{cpu[2]:.2f}; 1-minute load up to {result['max_load_avg_1min']:.1f} on "
          f"{os.cpu_count()} cores); images differ by at most {diff:.2e} (max {scale:.3g}); "
          f"wrote {path}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
