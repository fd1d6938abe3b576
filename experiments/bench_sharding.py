"""Multi-device speedup: the same path-traced render with 1 and with 2 host devices.

Each configuration runs in its own subprocess (``JAXRAY_HOST_DEVICES=1`` / ``=2``: the device count
is fixed when JAX starts), alternating 1, 2, 1, 2, ... ``--repeats`` times; the best render time of
each count is kept (compile time excluded). Reports samples/s for both, their ratio, and whether
the two images agree. Writes ``OUT/bench_sharding.json``.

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

ROOT = Path(__file__).resolve().parents[1]

WORKER = """
import dataclasses, json, sys
import numpy as np
import jaxray
scene = jaxray.load_scene({scene!r})
cam = dataclasses.replace(scene.camera, width={res}, height={res})
scene = scene.replace(camera=cam, accel={accel!r})
result = jaxray.render(scene, spp={spp}, seed=0, progress=False)
np.save({image!r}, result.image)
json.dump(result.stats, sys.stdout)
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
                trials.append({"devices": n, "repeat": rep, "time_s": s["time_s"],
                               "compile_s": s["compile_s"], "samples_per_s": s["samples_per_s"]})  # fmt: skip
                print(f"repeat {rep}: {n} device(s): {s['samples_per_s'] / 1e6:.3f} Msamples/s "
                      f"({s['time_s']:.2f} s render, {s['compile_s']:.1f} s compile)")  # fmt: skip
                if n not in best or s["time_s"] < best[n]["time_s"]:
                    best[n] = s
        diff = float(np.max(np.abs(images[1] - images[2])))
        scale = float(np.max(np.abs(images[1])))
    ratio = best[2]["samples_per_s"] / best[1]["samples_per_s"]
    result = {
        "scene": args.scene,
        "resolution": args.res,
        "spp": args.spp,
        "accel": args.accel,
        "samples_per_s": {"1": best[1]["samples_per_s"], "2": best[2]["samples_per_s"]},
        "speedup_2_over_1": ratio,
        "image_max_abs_diff": diff,
        "image_max": scale,
        "trials": trials,
        "machine": {"cpu_count": os.cpu_count(), "load_avg_1_5_15": list(os.getloadavg())},
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    path = write_json(args.out / "bench_sharding.json", result)
    print(f"2 devices / 1 device: {ratio:.2f}x samples/s; images differ by at most {diff:.2e} "
          f"(max {scale:.3g}); wrote {path}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
