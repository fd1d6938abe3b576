"""Path tracing the Mitsuba Cornell box: jaxray against Mitsuba 3 (llvm_ad_rgb), one run.

Measures samples/s of both renderers on the same scene (``cornell/mitsuba3_cbox/cbox-rgb.xml``,
256x256, max depth 6, both cores each) for each jaxray structure (``--accels``), jaxray's compile
time, and accuracy: the PSNR of each renderer at 64/256/1024 spp against a Mitsuba reference at
16,384 spp (cached under ``--cache``), so an unbiased jaxray shows the same PSNR as Mitsuba at
equal spp. Each Mitsuba image is timed after a warm-up render (its JIT compile excluded, as
jaxray's compile is reported apart).

    python experiments/bench_pathtrace.py --out results/pathtrace.json
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
from _machine import cpu_info
from _peers import import_mitsuba

import jaxray
from jaxray.data import data_path
from jaxray.io import read_image, write_image, write_json
from jaxray.metrics import relmse
from jaxray.render import clear_compile_cache


def mitsuba_render(mi, xml: Path, res: int, spp: int, max_depth: int, seed: int = 0):
    scene = mi.load_file(str(xml), res=res, spp=spp, max_depth=max_depth)
    mi.render(scene, spp=spp, seed=seed + 1000).numpy()  # warm-up: traces and compiles the kernel
    t0 = time.perf_counter()
    img = mi.render(scene, spp=spp, seed=seed).numpy()
    elapsed = time.perf_counter() - t0
    return np.asarray(img[..., :3], np.float32), elapsed


def _psnr_of_mse(mse: float, reference: np.ndarray) -> float:
    """PSNR for a given MSE, with ``jaxray.metrics.psnr``'s peak (the reference's maximum)."""
    return float(10 * np.log10(float(np.max(reference)) ** 2 / mse))


def _gap_stderr(j_mse: list, m_mse: list) -> float:
    """Standard error of the mean per-seed PSNR gap (nan for one seed)."""
    if len(j_mse) < 2:
        return float("nan")
    gaps = 10 * np.log10(np.asarray(m_mse) / np.asarray(j_mse))
    return float(np.std(gaps, ddof=1) / np.sqrt(len(gaps)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/pathtrace.json"))
    ap.add_argument("--cache", type=Path, default=Path("results/cache"))
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--max-depth", type=int, default=6)
    ap.add_argument("--spp", type=int, nargs="+", default=[64, 256, 1024])
    ap.add_argument("--ref-spp", type=int, default=16384)
    ap.add_argument("--speed-spp", type=int, default=64)
    ap.add_argument("--accels", nargs="+", default=["bvh", "brute"],
                    help="structures timed at --speed-spp")
    ap.add_argument("--accuracy-accel", default="brute",
                    help="structure rendered at every --spp for the PSNR comparison")
    ap.add_argument("--seeds", type=int, default=1,
                    help="seeds per accuracy row: PSNR of the mean MSE over them, and the "
                         "standard error of the per-seed gap (one seed's gap spreads ~1 dB)")
    args = ap.parse_args(argv)

    xml = data_path("cornell", "mitsuba3_cbox", "cbox-rgb.xml")
    if not xml.exists():
        print(f"needs {xml} (set JAXRAY_DATA)", file=sys.stderr)
        return 2
    mi = import_mitsuba()

    ref_file = args.cache / f"cbox_rgb_{args.res}_d{args.max_depth}_mitsuba_{args.ref_spp}spp.exr"
    if ref_file.exists():
        reference = read_image(ref_file)
    else:
        print(f"rendering the Mitsuba reference at {args.ref_spp} spp ...", flush=True)
        reference, _ = mitsuba_render(mi, xml, args.res, args.ref_spp, args.max_depth, seed=7)
        write_image(ref_file, reference)

    scene = jaxray.load_scene(xml)
    scene = scene.replace(
        camera=dataclasses.replace(scene.camera, width=args.res, height=args.res),
        integrator=dataclasses.replace(scene.integrator, max_depth=args.max_depth),
    )

    rows = []
    plan = [(spp, args.accuracy_accel) for spp in sorted(set(args.spp))]
    plan += [(args.speed_spp, a) for a in args.accels if (args.speed_spp, a) not in plan]
    mitsuba_cache: dict[int, tuple] = {}
    for spp, accel in sorted(plan):
        if spp not in mitsuba_cache:
            mitsuba_cache[spp] = mitsuba_render(mi, xml, args.res, spp, args.max_depth, seed=spp)
        mi_img, mi_s = mitsuba_cache[spp]
        clear_compile_cache()  # every row reports a real compile time
        jr = jaxray.render(scene.replace(accel=accel), spp=spp, seed=spp, progress=False)
        seeds = args.seeds if accel == args.accuracy_accel else 1
        j_mse = [float(np.mean((jr.image - reference) ** 2))]
        m_mse = [float(np.mean((mi_img - reference) ** 2))]
        for k in range(1, seeds):
            img = jaxray.render(scene.replace(accel=accel), spp=spp, seed=spp + 7919 * k,
                                progress=False).image
            j_mse.append(float(np.mean((img - reference) ** 2)))
            m_img, _ = mitsuba_render(mi, xml, args.res, spp, args.max_depth, seed=spp + 7919 * k)
            m_mse.append(float(np.mean((m_img - reference) ** 2)))
        row = {
            "spp": spp,
            "accel": accel,
            "mitsuba_s": mi_s,
            "mitsuba_samples_per_s": args.res**2 * spp / mi_s,
            "jaxray_s": jr.stats["time_s"],
            "jaxray_compile_s": jr.stats["compile_s"],
            "jaxray_samples_per_s": jr.stats["samples_per_s"],
            "seeds": seeds,
            "mitsuba_psnr": _psnr_of_mse(np.mean(m_mse), reference),
            "jaxray_psnr": _psnr_of_mse(np.mean(j_mse), reference),
            "psnr_gap_stderr_db": _gap_stderr(j_mse, m_mse),
            "mitsuba_relmse": relmse(mi_img, reference),
            "jaxray_relmse": relmse(jr.image, reference),
            "jaxray_nonfinite": jr.stats["nonfinite_samples"],
        }
        row["speed_ratio"] = row["jaxray_samples_per_s"] / row["mitsuba_samples_per_s"]
        row["psnr_gap_db"] = row["jaxray_psnr"] - row["mitsuba_psnr"]
        rows.append(row)
        print(
            f"spp {spp:5d} {accel:5s}: jaxray {row['jaxray_samples_per_s'] / 1e6:6.3f} Ms/s "
            f"(compile {row['jaxray_compile_s']:.1f} s)  mitsuba "
            f"{row['mitsuba_samples_per_s'] / 1e6:6.3f} Ms/s  ratio {row['speed_ratio']:.3f}  "
            f"PSNR jaxray {row['jaxray_psnr']:.2f} mitsuba {row['mitsuba_psnr']:.2f} dB",
            flush=True,
        )
    write_json(
        args.out,
        {
            "benchmark": "path tracing cbox-rgb.xml",
            "resolution": args.res,
            "max_depth": args.max_depth,
            "reference": {"renderer": "mitsuba llvm_ad_rgb", "spp": args.ref_spp},
            "machine": cpu_info(),
            "versions": {"jaxray": jaxray.__version__, "mitsuba": mi.__version__},
            "jaxray_devices": len(__import__("jax").devices()),
            "rows": rows,
        },
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
