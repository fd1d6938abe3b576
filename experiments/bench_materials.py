"""The Stanford bunny in the Cornell box in three materials: jaxray's path tracer against Mitsuba 3
(llvm_ad_rgb), one run per material (issue 4's numbers).

For each material (diffuse, rough gold: GGX alpha 0.15 with gold's complex IOR, glass: smooth
dielectric eta 1.5) the scene ``configs/scenes/bunny-in-box.yaml`` is exported to Mitsuba with
``jaxray.interop.to_mitsuba`` (the same geometry, camera, BSDF parameters, box filter, independent
sampler, max depth and roulette depth), Mitsuba renders a reference at ``--ref-spp`` (cached under
``--cache``), and both renderers render at every ``--spp``: samples/s (jaxray's compile reported
apart, Mitsuba's JIT excluded by a warm-up) and accuracy over ``--seeds`` renders each.

Accuracy is given two ways. ``*_psnr``: the PSNR of the mean MSE against the reference (issue 4's
measure); at 64 spp about 90% of that error sits in the ~140 pixels that see the light, so one
render's MSE spreads ~1 dB from seed to seed in either renderer and the gap needs many seeds
(``psnr_gap_stderr_db``: its standard error from each pixel's variance, see ``_noise.mse_sd``;
``psnr_gap_seed_stderr_db``: the spread of the per-seed gaps, unreliable for few seeds).
``*_noise_psnr``: the PSNR of the expected variance of one render, estimated from the spread of
its 16 pass images (``experiments/_noise.py``; ~15 times the degrees of freedom of one squared
error per pixel and render), with a jackknife standard error; ``noise_gap_per_pixel_db``: the
same gap as a mean over the pixels of their log variance ratios, robust to the rare bright paths
that sway the sum; ``*_bias2``: the mean squared bias against the reference (MSE of the mean of
all renders, less its variance and the reference's), about 0 +- its noise for an unbiased
renderer; ``jaxray_mitsuba_z2``: the squared difference of the two mean images in units of its
variance, about 1 where both estimate the same image. Equal noise PSNRs and no bias mean equal
expected PSNR: MSE = variance + bias^2 (+ the reference's own variance, the same for both).

About half of either renderer's variance sits in the ~30 pixels on the edge of the luminaire seen
directly (each camera sample hits it or not), so the noise gap measures mostly how those pixels'
camera samples fell, whatever the bunny's material; seeds are fixed per (spp, render, material),
so a rerun repeats the same samples: ``--seed-offset K`` draws independent ones.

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
from _machine import cpu_info
from _noise import (
    jaxray_pass_images,
    mitsuba_pass_images,
    mse_sd,
    pass_noise,
    per_pixel_gap_db,
    z2,
)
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

#: Pass images per render for the noise estimate (each render of ``spp`` is 16 passes of
#: ``spp / 16``).
PASSES = 16


def _seed(spp: int, k: int, material: int) -> int:
    """Seed of render ``k`` (``--seed-offset`` added): distinct per spp, render and material
    (the same seed in two materials would give the same camera samples and so the same
    light-edge error)."""
    return 1 + spp + 7919 * k + 104729 * material


def _bias2(mean: np.ndarray, reference: np.ndarray, noise: float) -> float:
    """Mean squared bias of ``mean`` against ``reference``: their mean squared difference less
    the variance it holds (``noise``: that of ``mean`` plus the reference's own)."""
    return float(np.mean((mean - reference) ** 2)) - noise


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/materials.json"))
    ap.add_argument("--cache", type=Path, default=Path("results/cache"))
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--max-depth", type=int, default=6)
    ap.add_argument("--spp", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--ref-spp", type=int, default=8192)
    ap.add_argument("--materials", nargs="+", default=list(MATERIALS), choices=list(MATERIALS))
    ap.add_argument("--seeds", type=int, default=2,
                    help="renders per row and renderer: PSNR of the mean MSE over them with the "
                         "standard error of the per-seed gap (one seed's gap spreads ~1.5 dB at "
                         "64 spp), and the noise estimate from all their pass images")
    ap.add_argument("--seed-offset", type=int, default=0,
                    help="renders K.. K+seeds-1 (default 0): another K gives independent samples")
    args = ap.parse_args(argv)

    mi = import_mitsuba()
    base = jaxray.load_scene("bunny-in-box")
    base = base.replace(
        camera=dataclasses.replace(base.camera, width=args.res, height=args.res),
        integrator=dataclasses.replace(base.integrator, max_depth=args.max_depth),
    )
    rows = []
    for im, name in enumerate(args.materials):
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
        reference = np.asarray(reference, np.float64)
        for spp in args.spp:
            if spp % PASSES:
                raise SystemExit(f"--spp {spp}: expected a multiple of {PASSES}")
            # warm-up: traces and compiles the kernel; .numpy() waits for Dr.Jit's lazy evaluation
            mi.render(mscene, spp=spp, seed=1000 + spp).numpy()
            t0 = time.perf_counter()
            mi.render(mscene, spp=spp, seed=spp).numpy()
            m_s = time.perf_counter() - t0
            clear_compile_cache()
            r = jaxray.render(scene, spp=spp, seed=spp, progress=False)  # timed, default passes
            j_pass, m_pass, j_mse, m_mse = [], [], [], []
            for k in range(args.seeds):
                s_k = _seed(spp, k + args.seed_offset, im)
                j_pass.append(jaxray_pass_images(scene, spp, PASSES, s_k))
                m_pass.append(mitsuba_pass_images(mi, mscene, spp, PASSES, s_k))
                j_mse.append(float(np.mean((j_pass[-1].mean(0) - reference) ** 2)))
                m_mse.append(float(np.mean((m_pass[-1].mean(0) - reference) ** 2)))
            j_pass, m_pass = np.concatenate(j_pass), np.concatenate(m_pass)
            j_mean, j_var, j_se = pass_noise(j_pass, PASSES)
            m_mean, m_var, m_se = pass_noise(m_pass, PASSES)
            # spread of the realized gap: one render's MSE spreads by mse_sd about its mean
            gap_se = 10 / np.log(10) * np.hypot(mse_sd(j_pass, PASSES) / np.mean(j_mse),
                                                mse_sd(m_pass, PASSES) / np.mean(m_mse))
            j_noise, m_noise = float(j_var.mean()), float(m_var.mean())
            px_gap, px_gap_se = per_pixel_gap_db(j_var, m_var)
            # the reference's own variance, from Mitsuba's per-sample variance
            ref_noise = m_noise * spp / args.ref_spp
            row = {
                "material": name,
                "spp": spp,
                "jaxray_samples_per_s": r.stats["samples_per_s"],
                "jaxray_compile_s": r.stats["compile_s"],
                "mitsuba_samples_per_s": args.res**2 * spp / m_s,
                "seeds": args.seeds,
                "jaxray_psnr": _psnr_of_mse(np.mean(j_mse), reference),
                "mitsuba_psnr": _psnr_of_mse(np.mean(m_mse), reference),
                "psnr_gap_stderr_db": float(gap_se / np.sqrt(args.seeds)),
                "psnr_gap_seed_stderr_db": _gap_stderr(j_mse, m_mse),
                "jaxray_mse": float(np.mean(j_mse)),
                "mitsuba_mse": float(np.mean(m_mse)),
                "jaxray_variance": j_noise,
                "mitsuba_variance": m_noise,
                "jaxray_noise_psnr": _psnr_of_mse(j_noise, reference),
                "mitsuba_noise_psnr": _psnr_of_mse(m_noise, reference),
                "noise_gap_db": float(10 * np.log10(m_noise / j_noise)),
                "noise_gap_stderr_db": float(
                    10 / np.log(10) * np.hypot(j_se / j_noise, m_se / m_noise)
                ),
                "noise_gap_per_pixel_db": px_gap,
                "noise_gap_per_pixel_stderr_db": px_gap_se,
                "jaxray_bias2": _bias2(j_mean, reference, j_noise / args.seeds + ref_noise),
                "mitsuba_bias2": _bias2(m_mean, reference, m_noise / args.seeds + ref_noise),
                "jaxray_mitsuba_z2": z2(j_mean, j_var / args.seeds, m_mean, m_var / args.seeds),
                "jaxray_nonfinite": r.stats["nonfinite_samples"],
            }
            row["speed_ratio"] = row["jaxray_samples_per_s"] / row["mitsuba_samples_per_s"]
            row["psnr_gap_db"] = row["jaxray_psnr"] - row["mitsuba_psnr"]
            rows.append(row)
            print(f"{name:10s} spp {spp:5d}: speed ratio {row['speed_ratio']:.3f}, PSNR jaxray "
                  f"{row['jaxray_psnr']:.2f} mitsuba {row['mitsuba_psnr']:.2f} dB (gap "
                  f"{row['psnr_gap_db']:+.2f} +- {row['psnr_gap_stderr_db']:.2f}), noise PSNR "
                  f"gap {row['noise_gap_db']:+.2f} +- {row['noise_gap_stderr_db']:.2f} dB (per pixel "
                  f"{px_gap:+.2f} +- {px_gap_se:.2f}), bias^2 / "
                  f"variance {row['jaxray_bias2'] / j_noise:+.3f} / "
                  f"{row['mitsuba_bias2'] / m_noise:+.3f}, z2 jaxray vs mitsuba "
                  f"{row['jaxray_mitsuba_z2']:.3f}", flush=True)
    write_json(args.out, {
        "scene": "configs/scenes/bunny-in-box.yaml (Stanford bunny, 69,451 triangles)",
        "resolution": args.res, "max_depth": args.max_depth,
        "reference": {"renderer": "mitsuba llvm_ad_rgb", "spp": args.ref_spp},
        "passes_per_render": PASSES,
        "seed_offset": args.seed_offset,
        "rows": rows,
        "machine": {**cpu_info(), "load_avg": list(os.getloadavg())},
    })
    return 0


if __name__ == "__main__":
    sys.exit(main())
