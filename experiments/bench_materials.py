"""The Stanford bunny in the Cornell box in three materials: jaxray's path tracer against Mitsuba 3
(llvm_ad_rgb), one run per material (issue 4's numbers).

For each material (diffuse, rough gold: GGX alpha 0.15 with gold's complex IOR, glass: smooth
dielectric eta 1.5) the scene ``configs/scenes/bunny-in-box.yaml`` is exported to Mitsuba with
``jaxray.interop.to_mitsuba`` (the same geometry, camera and BSDF parameters), Mitsuba renders a
reference at ``--ref-spp`` (cached under ``--cache``), and both renderers render at every
``--spp``: samples/s (jaxray's compile reported apart, Mitsuba's JIT excluded by a warm-up) and
PSNR against the reference. An unbiased jaxray shows the same PSNR as Mitsuba at equal spp.

    python experiments/bench_materials.py --out results/materials.json
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np
from _peers import import_mitsuba
from bench_pathtrace import _gap_stderr, _psnr_of_mse

import jaxray
from jaxray.interop import to_mitsuba
from jaxray.io import read_image, write_image, write_json
from jaxray.render import clear_compile_cache
from jaxray.scene.description import Material

MATERIALS = {
    "diffuse": Material(type="diffuse", reflectance=(0.8, 0.8, 0.8), two_sided=True),
    "rough_gold": Material(
        type="roughconductor", params=(("alpha", 0.15), ("distribution", "ggx"), ("material", "Au"))
    ),
    "glass": Material(type="dielectric", params=(("eta", 1.5),)),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/materials.json"))
    ap.add_argument("--cache", type=Path, default=Path("results/cache"))
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--max-depth", type=int, default=6)
    ap.add_argument("--spp", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--ref-spp", type=int, default=8192)
    ap.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=list(MATERIALS))
    ap.add_argument("--seeds", type=int, default=1,
                    help="seeds per row: PSNR of the mean MSE over them, and the standard error "
                         "of the per-seed gap (one seed's gap spreads ~1.5 dB at 64 spp)")
    args = ap.parse_args(argv)

    mi = import_mitsuba()
    base = jaxray.load_scene("bunny-in-box")
    base = base.replace(
        camera=dataclasses.replace(base.camera, width=args.res, height=args.res),
        integrator=dataclasses.replace(base.integrator, max_depth=args.max_depth),
    )
    rows = []
    for name in args.materials:
        scene = base.replace(materials={**base.materials, "bunny": MATERIALS[name]})
        d, unsupported = to_mitsuba(scene)
        if unsupported:
            print(f"{name}: not exported exactly: {unsupported}", file=sys.stderr)
            return 2
        ref_file = args.cache / f"bunny_box_{name}_{args.res}_d{args.max_depth}_{args.ref_spp}spp.exr"
        mscene = mi.load_dict(d)
        if ref_file.exists():
            reference = read_image(ref_file)
        else:
            print(f"{name}: Mitsuba reference at {args.ref_spp} spp ...", flush=True)
            reference = np.asarray(mi.render(mscene, spp=args.ref_spp, seed=7), np.float32)[..., :3]
            write_image(ref_file, reference)
        for spp in args.spp:
            mi.render(mscene, spp=spp, seed=1000 + spp)  # warm-up: traces and compiles the kernel
            t0 = time.perf_counter()
            m_img = np.asarray(mi.render(mscene, spp=spp, seed=spp), np.float32)[..., :3]
            m_s = time.perf_counter() - t0
            clear_compile_cache()
            r = jaxray.render(scene, spp=spp, seed=spp, progress=False)
            j_mse = [float(np.mean((r.image - reference) ** 2))]
            m_mse = [float(np.mean((m_img - reference) ** 2))]
            for k in range(1, args.seeds):
                s_k = spp + 7919 * k
                img = jaxray.render(scene, spp=spp, seed=s_k, progress=False).image
                j_mse.append(float(np.mean((img - reference) ** 2)))
                m_k = np.asarray(mi.render(mscene, spp=spp, seed=s_k), np.float32)[..., :3]
                m_mse.append(float(np.mean((m_k - reference) ** 2)))
            row = {
                "material": name,
                "spp": spp,
                "jaxray_samples_per_s": r.stats["samples_per_s"],
                "jaxray_compile_s": r.stats["compile_s"],
                "mitsuba_samples_per_s": args.res**2 * spp / m_s,
                "seeds": args.seeds,
                "jaxray_psnr": _psnr_of_mse(np.mean(j_mse), reference),
                "mitsuba_psnr": _psnr_of_mse(np.mean(m_mse), reference),
                "psnr_gap_stderr_db": _gap_stderr(j_mse, m_mse),
                "jaxray_nonfinite": r.stats["nonfinite_samples"],
            }
            row["speed_ratio"] = row["jaxray_samples_per_s"] / row["mitsuba_samples_per_s"]
            row["psnr_gap_db"] = row["jaxray_psnr"] - row["mitsuba_psnr"]
            rows.append(row)
            print(f"{name:10s} spp {spp:5d}: speed ratio {row['speed_ratio']:.3f}, PSNR jaxray "
                  f"{row['jaxray_psnr']:.2f} mitsuba {row['mitsuba_psnr']:.2f} dB", flush=True)
    write_json(args.out, {
        "scene": "configs/scenes/bunny-in-box.yaml (Stanford bunny, 69,451 triangles)",
        "resolution": args.res, "max_depth": args.max_depth,
        "reference": {"renderer": "mitsuba llvm_ad_rgb", "spp": args.ref_spp},
        "rows": rows,
        "machine": {"cpu_count": os.cpu_count(), "load_avg": list(os.getloadavg())},
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
