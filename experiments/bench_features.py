"""What compiling only the BSDF kinds a scene uses saves: compile time and samples/s.

The built-in Cornell box (diffuse only: one BSDF table, no dispatch) against the same box plus one
hidden triangle of every other registered BSDF kind (behind the camera, never seen: the image is
the same, but the integrator must compile and evaluate every kind at every hit).

    python experiments/bench_features.py --out results/features.json
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
from _machine import cpu_info

import jaxray
from jaxray.io import write_json
from jaxray.metrics import relmse
from jaxray.scene.description import Material, Shape

#: One parameter set per registered kind (the names ``jaxray.materials.make`` takes).
EXTRA_KINDS = {
    "oren_nayar": Material("oren_nayar", params=(("sigma", 0.3),)),
    "phong": Material("phong", params=(("exponent", 20.0), ("specular", 0.5))),
    "blinn_phong": Material("blinn_phong", params=(("exponent", 20.0), ("specular", 0.5))),
    "torrance_sparrow": Material("torrance_sparrow", params=(("alpha", 0.2),)),
    "mirror": Material("mirror", reflectance=(0.9, 0.9, 0.9)),
    "conductor": Material("conductor", params=(("material", "Au"),)),
    "roughconductor": Material("roughconductor", params=(("alpha", 0.2), ("material", "Cu"))),
    "dielectric": Material("dielectric", params=(("eta", 1.5),)),
    "roughdielectric": Material("roughdielectric", params=(("alpha", 0.2), ("eta", 1.5))),
}


def with_every_kind(scene):
    shapes, materials = list(scene.shapes), dict(scene.materials)
    for i, (name, mat) in enumerate(EXTRA_KINDS.items()):
        # A small triangle behind the camera (z < -800), outside the view and the box.
        x = 100.0 * i
        v = np.array([[x, 0, -900], [x + 1, 0, -900], [x, 1, -900]], np.float32)
        shapes.append(Shape(f"hidden_{name}", v, np.array([[0, 1, 2]], np.int32), name))
        materials[name] = mat
    return scene.replace(shapes=tuple(shapes), materials=materials).validate()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results/features.json"))
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--spp", type=int, default=32)
    args = ap.parse_args(argv)
    base = jaxray.load_scene("cornell-box")
    base = base.replace(camera=dataclasses.replace(base.camera, width=args.res, height=args.res))
    rows = []
    images = {}
    for label, scene in [("scene kinds only", base), ("every kind", with_every_kind(base))]:
        r = jaxray.render(scene, spp=args.spp, seed=1, progress=False)
        images[label] = r.image
        rows.append(
            {
                "variant": label,
                "bsdf_kinds": len(r.stats["bsdf_kinds"]),
                "compile_s": r.stats["compile_s"],
                "samples_per_s": r.stats["samples_per_s"],
            }
        )
        print(rows[-1], flush=True)
    a, b = rows
    result = {
        "benchmark": "BSDF kinds compiled: Cornell box",
        "resolution": args.res,
        "spp": args.spp,
        "rows": rows,
        "machine": cpu_info(),
        "compile_ratio": b["compile_s"] / a["compile_s"],
        "speedup_of_skipping": a["samples_per_s"] / b["samples_per_s"],
        "relmse_between_images": relmse(images["every kind"], images["scene kinds only"]),
    }
    write_json(args.out, result)
    print(f"compile x{result['compile_ratio']:.2f} with every kind; skipping unused kinds is "
          f"x{result['speedup_of_skipping']:.2f} faster; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
