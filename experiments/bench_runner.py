"""Runner overhead: what ``jaxray experiment`` spends besides rendering, for one ~10 s render.

A one-run experiment (Cornell box, path tracer, ``--res``, ``--spp``, 24 logged passes, EXR + PNG,
snapshots, tables, figures) runs in a fresh subprocess whose reference is already cached (a first,
untimed invocation renders it), then a second run (another seed) in the same process: the cold
run pays the process's first imports and eager operations, the warm one is a sweep's steady state.
Per run: ``overhead_s = wall_s - time_s - compile_s - accel_build_s`` and its parts (``setup_s``,
``log_s`` metrics, ``checkpoint_s``, ``write_s``, ``other_s``), ``overhead_frac`` = overhead /
render time; per invocation the runner's phases (prepare, reference, runs, tables, figures).
Records load averages and the worker's CPU time. Writes ``OUT/bench_runner.json``.

    python experiments/bench_runner.py --res 128 --spp 64 --out results
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from _machine import cpu_info

ROOT = Path(__file__).resolve().parents[1]

CONFIG = """\
name: bench_runner
description: one ~10 s path-traced render through the experiment runner
scene: cornell-box
film: {{width: {res}, height: {res}}}
spp: {spp}
seed: {seed}
reference: {{integrator: path, spp: 16, max_depth: 6, spp_per_pass: 16}}
methods:
  - {{name: path, integrator: path, max_depth: 6, spp_per_pass: {spp_pass}}}
log_points: {log_points}
snapshots: 8
"""

WORKER = """
import json, sys, time
t0 = time.perf_counter()
from jaxray.config import load_experiment
from jaxray.experiment import run_experiment
import_s = time.perf_counter() - t0
out = []
for path in {configs!r}:
    res = run_experiment(load_experiment(path), {out!r}, log=lambda s: None)
    run = json.load(open(f"{out}/runs/{{res.rendered[0]}}/result.json"))
    out.append({{"phases": res.timings, "timings": run["timings"], "stats": run["stats"]}})
print(json.dumps({{"import_s": import_s, "runs": out}}))
"""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--res", type=int, default=128)
    p.add_argument("--spp", type=int, default=64)
    p.add_argument("--spp-per-pass", type=int, default=4)
    p.add_argument("--log-points", type=int, default=24)
    p.add_argument("--out", type=Path, default=ROOT / "results")
    args = p.parse_args(argv)

    from jaxray.io import write_json

    env = dict(os.environ, PYTHONPATH=str(ROOT))
    with tempfile.TemporaryDirectory() as tmp:
        configs = []
        for seed in (1, 2, 3):
            path = Path(tmp) / f"seed{seed}.yaml"
            path.write_text(CONFIG.format(res=args.res, spp=args.spp, seed=seed,
                                          spp_pass=args.spp_per_pass,
                                          log_points=args.log_points))  # fmt: skip
            configs.append(str(path))
        work = str(Path(tmp) / "out")
        warm_up = textwrap.dedent(WORKER.format(configs=configs[:1], out=work))
        # the first invocation renders and caches the reference (untimed)
        subprocess.run([sys.executable, "-c", warm_up], env=env, check=True, capture_output=True)
        load_before = os.getloadavg()
        cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        code = textwrap.dedent(WORKER.format(configs=configs[1:], out=work))
        proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                              text=True, check=False)  # fmt: skip
        process_s = time.perf_counter() - t0
        cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            raise SystemExit(f"worker failed:\n{proc.stderr[-4000:]}")
        data = json.loads(proc.stdout.strip().splitlines()[-1])
    runs = dict(zip(("cold", "warm"), data["runs"]))
    result = {
        "scene": "cornell-box",
        "resolution": args.res,
        "spp": args.spp,
        "spp_per_pass": args.spp_per_pass,
        "log_points": args.log_points,
        "devices": runs["cold"]["stats"]["devices"],
        "process_s": process_s,
        "import_s": data["import_s"],
        "worker_cpu_s": (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime),
        "runs": runs,
        "machine": {
            **cpu_info(),
            "load_avg_1_5_15_before": list(load_before),
            "load_avg_1_5_15_after": list(os.getloadavg()),
        },
        "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    path = write_json(args.out / "bench_runner.json", result)
    for name, r in runs.items():
        t = r["timings"]
        parts = ", ".join(f"{k[:-2]} {t[k]:.3f}" for k in
                          ("setup_s", "log_s", "checkpoint_s", "write_s", "other_s"))  # fmt: skip
        print(f"{name}: render {t['time_s']:.2f} s, compile {t['compile_s']:.2f} s, overhead "
              f"{t['overhead_s']:.3f} s = {100 * t['overhead_frac']:.1f}% of the render ({parts}); "
              f"runner phases " + ", ".join(f"{k[:-2]} {v:.2f}" for k, v in r["phases"].items()))
    print(f"load average {load_before[0]:.1f} -> {os.getloadavg()[0]:.1f}; wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
