"""Command line: ``jaxray render SCENE --out DIR``.

Input errors (missing files, malformed scenes, bad values) print one message naming the file and
field and exit with code 2, writing nothing."""

from __future__ import annotations

import argparse
import dataclasses
import platform
import sys
from pathlib import Path

from ._errors import JaxrayError
from .distributed import initialize_from_env, is_main_process

EXIT_BAD_INPUT = 2
CHECKPOINT = "checkpoint.npz"


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="jaxray", description="JAX physically based renderer")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a scene to DIR/image.exr, image.png, render.json")
    r.add_argument("scene", help="scene file (.yaml/.yml, Mitsuba .xml) or built-in name (cornell-box)")
    r.add_argument("--out", required=True, type=Path, help="output directory")
    r.add_argument("--spp", type=_positive_int, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--width", type=_positive_int)
    r.add_argument("--height", type=_positive_int)
    r.add_argument("--integrator", help="integrator name (default: the scene's)")
    r.add_argument("--max-depth", type=_positive_int, help="longest path, in segments")
    r.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="integrator parameter (repeatable), e.g. --param mode=depth; VALUE is "
                        "read as YAML (numbers, true/false, [lists])")
    r.add_argument("--overwrite", action="store_true", help="replace an existing output directory")
    r.add_argument("--checkpoint-every", type=float, default=10.0, metavar="SECONDS",
                   help="save DIR/checkpoint.npz this often; a killed render resumes from it")
    r.add_argument("--no-progress", action="store_true")
    e = sub.add_parser("experiment", help="run an experiment config (methods x sweep) into DIR")
    e.add_argument("config", type=Path, help="experiment file, e.g. configs/experiments/smoke.yaml")
    e.add_argument("--out", required=True, type=Path, help="output directory (runs resume here)")
    e.add_argument("--dry-run", action="store_true", help="list the runs and whether they are done")
    e.add_argument("--no-progress", action="store_true")
    f = sub.add_parser("fit", help="fit the cone estimator's radius to a reference (DIR/fit.json)")
    f.add_argument("config", type=Path, help="fit config, e.g. configs/experiments/cone_fit.yaml")
    f.add_argument("--out", required=True, type=Path, help="output directory")
    return p


def _versions() -> dict:
    import jax
    import jaxlib

    from . import __version__

    return {
        "jaxray": __version__,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "python": platform.python_version(),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


def _params(params: tuple, items: list[str]) -> tuple:
    """``params`` updated by ``NAME=VALUE`` items (values parsed as YAML scalars or lists)."""
    import yaml

    out = dict(params)
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise JaxrayError(f"--param {item!r}: expected NAME=VALUE, e.g. --param mode=depth")
        try:
            v = yaml.safe_load(value)
        except yaml.YAMLError:
            raise JaxrayError(f"--param {item!r}: VALUE is not valid YAML") from None
        if isinstance(v, list):
            v = tuple(v)
        if not isinstance(v, (bool, int, float, str, tuple)):
            raise JaxrayError(f"--param {item!r}: expected a number, string, boolean or list")
        out[name.strip()] = v
    return tuple(sorted(out.items()))


def cmd_render(args) -> int:
    from .io import write_image, write_json
    from .render import render
    from .scene import load_scene

    out: Path = args.out
    ckpt = out / CHECKPOINT
    if out.exists() and not args.overwrite:
        others = [p.name for p in out.iterdir() if p.name != CHECKPOINT and not p.name.startswith(".")]
        if others:
            raise JaxrayError(
                f"{out}: output directory already holds {', '.join(sorted(others))}; "
                "pass --overwrite to replace it"
            )
    elif args.overwrite:
        ckpt.unlink(missing_ok=True)
    scene = load_scene(args.scene)
    cam = scene.camera
    if args.width or args.height:
        cam = dataclasses.replace(cam, width=args.width or cam.width, height=args.height or cam.height)
    integ = scene.integrator
    if args.integrator and args.integrator != integ.type:  # the scene's parameters are for its own
        integ = dataclasses.replace(integ, type=args.integrator, params=())
    if args.param:
        integ = dataclasses.replace(integ, params=_params(integ.params, args.param))
    if args.max_depth:
        integ = dataclasses.replace(integ, max_depth=args.max_depth)
    scene = scene.replace(camera=cam, integrator=integ, spp=args.spp or scene.spp).validate()
    result = render(
        scene,
        spp=scene.spp,
        seed=args.seed,
        progress=not args.no_progress,
        checkpoint=ckpt,
        checkpoint_every_s=args.checkpoint_every,
    )
    if not is_main_process():  # a multi-process run: every process has the image, one writes it
        return 0
    write_image(out / "image.exr", result.image)
    write_image(out / "image.png", result.image)
    write_json(
        out / "render.json",
        {
            "scene": args.scene,
            "seed": args.seed,
            "config": {
                "spp": scene.spp,
                "width": cam.width,
                "height": cam.height,
                "integrator": dataclasses.asdict(integ),
                "accel": scene.accel,
            },
            "stats": result.stats,
            "versions": _versions(),
        },
    )
    ckpt.unlink(missing_ok=True)
    s = result.stats
    if s["resumed_from_pass"]:
        print(f"resumed from pass {s['resumed_from_pass']} of {s['passes']} ({ckpt})")
    print(
        f"wrote {out}/image.exr, image.png, render.json: {s['spp']} spp, "
        f"{s['time_s']:.2f} s render + {s['compile_s']:.2f} s compile, "
        f"{s['samples_per_s'] / 1e6:.3f} Msamples/s on {s['devices']} device(s)"
    )
    return 0


def cmd_experiment(args) -> int:
    from .config import load_experiment
    from .experiment import run_experiment, summary

    res = run_experiment(load_experiment(args.config), args.out, progress=not args.no_progress,
                         dry_run=args.dry_run)
    if not args.dry_run:
        print(summary(res))
        print(f"{len(res.rendered)} rendered, {len(res.skipped_runs)} already done, "
              f"{len(res.failed)} failed; table {args.out / 'runs.csv'}")
    return 1 if res.failed else 0


def cmd_fit(args) -> int:
    from .cones.fit import load_fit_config, run_fit_config

    rep = run_fit_config(load_fit_config(args.config), args.out, source=str(args.config))
    print(f"wrote {args.out}/fit.json: {rep['params']}, MSE {rep['initial_mse']:.4g} -> "
          f"{rep['final_mse']:.4g} in {rep['iterations']} steps, {rep['time_s']:.2f} s")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        initialize_from_env()
        if args.command == "render":
            return cmd_render(args)
        if args.command == "experiment":
            return cmd_experiment(args)
        if args.command == "fit":
            return cmd_fit(args)
    except JaxrayError as e:
        print(f"jaxray: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return 1


if __name__ == "__main__":
    sys.exit(main())
