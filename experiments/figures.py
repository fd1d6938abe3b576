"""The thesis's Fig 4.28 (materials) and Fig 4.29 (Whitted recursion 2 / 3 / 4), from their
experiment configs (``configs/experiments/materials.yaml``, ``recursion.yaml``).

Each config is run with the experiment runner (``jaxray.experiment.run_experiment``: cached,
resumable, scored against its reference) under ``OUT/<name>/``; the figure puts the runs' final
images next to the reference, tone-mapped to sRGB, with each run's label and PSNR, and is
written to ``OUT/fig_4_28_materials.png`` / ``OUT/fig_4_29_recursion.png``. Both scenes need the
data folder (Stanford dragon).

    python experiments/figures.py --out results
    python experiments/figures.py --out /tmp/figs --res 64 --spp 4 --ref-spp 16   # quick check
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from jaxray.config import load_experiment
from jaxray.data import has_data
from jaxray.experiment import load_base_scene, reference_key, run_experiment
from jaxray.io import atomic_path, linear_to_srgb, read_image

ROOT = Path(__file__).resolve().parents[1]
FIGURES = {
    "materials": ("fig_4_28_materials.png", "Fig 4.28: glass, rough gold, diffuse gold"),
    "recursion": ("fig_4_29_recursion.png", "Fig 4.29: Whitted recursion depth"),
}


def _config(name: str, res: int | None, spp: int | None, ref_spp: int | None):
    cfg = load_experiment(ROOT / "configs" / "experiments" / f"{name}.yaml")
    if res:
        cfg = dataclasses.replace(cfg, width=res, height=res)
    if spp:
        cfg = dataclasses.replace(cfg, spp=spp)
    if ref_spp:
        cfg = dataclasses.replace(cfg, reference=dataclasses.replace(cfg.reference, spp=ref_spp))
    return cfg


def figure(name: str, out: Path, *, res=None, spp=None, ref_spp=None, progress=False) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = _config(name, res, spp, ref_spp)
    folder = out / name
    result = run_experiment(cfg, folder, progress=progress)
    if result.failed:
        raise RuntimeError(f"{name}: runs failed: {result.failed} (see {folder}/runs/*/error.txt)")
    rows = sorted(result.rows, key=lambda r: str(r.get("label")))
    scene = load_base_scene(cfg)
    ref = read_image(folder / cfg.reference.cache / reference_key(cfg, scene) / "image.exr")
    panels = [(f"{r['label']}\nPSNR {r['psnr']:.1f} dB", read_image(folder / "runs" / r["key"]
                                                                    / "image.exr"))
              for r in rows]
    panels.append((f"reference: {cfg.reference.integrator}, {cfg.reference.spp} spp", ref))
    fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels), 3.6), squeeze=False)
    for ax, (title, img) in zip(axes[0], panels, strict=True):
        ax.imshow(linear_to_srgb(np.asarray(img)))
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(FIGURES[name][1], fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    path = out / FIGURES[name][0]
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--only", choices=sorted(FIGURES), action="append")
    ap.add_argument("--res", type=int, help="override the configs' film resolution (square)")
    ap.add_argument("--spp", type=int, help="override the runs' samples per pixel")
    ap.add_argument("--ref-spp", type=int, help="override the references' samples per pixel")
    ap.add_argument("--progress", action="store_true")
    args = ap.parse_args(argv)
    if not has_data():
        print("figures: the scenes need the data folder (set JAXRAY_DATA)", file=sys.stderr)
        return 2
    for name in args.only or sorted(FIGURES):
        path = figure(name, args.out, res=args.res, spp=args.spp, ref_spp=args.ref_spp,
                      progress=args.progress)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
