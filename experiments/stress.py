"""Numerical stability stress report: translation/scale sweeps of every scene case in
``tests.stress.SCENE_CASES`` (image difference vs the untransformed render per magnitude), with
the default world-origin rebasing of ``scene_arrays`` and in raw world coordinates
(``origin=None``: what the spawn offsets alone achieve), the far-apart cases of
``tests.stress.FAR_CASES`` under each rebasing origin, degenerate-ray cases, pathological lights and materials under ``jax_debug_nans``, float32 vs
float64 (renders and primary hits), and the bad-input corpus through the CLI.

    python experiments/stress.py [--out results] [--quick]

Writes ``results/stress.json`` (all numbers), ``results/stress.md`` (the report) and
``results/stress_translation.png`` (rel. MSE / error vs translation), atomically.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax

import jaxray
from jaxray.io import write_json
from tests.stress import (
    FAR_CASES,
    FAR_DISTANCES,
    ORIGINS,
    RENDERER,
    SCALES,
    SCENE_CASES,
    cornell,
    float64_render,
    nonfinite_pixels,
    pathological_lights,
    pathological_materials,
    rel_mse,
    run_far_case,
    run_scene_case,
)

SWEEP = (0.0, 1e1, 1e2, 3e2, 1e3, 3e3, 1e4, 3e4, 1e5, 3e5, 1e6)
QUICK = (0.0, 1e2, 1e4, 1e6)


def _strip(m: dict) -> dict:
    return {k: v for k, v in m.items() if not k.startswith("_")}


def _atomic_write_text(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        fh.write(text)
    os.replace(tmp, path)


def sweep_cases(translations, scales, origin="bounds") -> dict:
    """Each case translated and scaled, arrays rebased on ``origin`` (None: raw world
    coordinates), against the untransformed render with the same origin option."""
    out = {}
    for name, case in SCENE_CASES.items():
        t0 = time.perf_counter()
        ref = run_scene_case(case, origin=origin)
        kw = {"reference": ref["_image"], "origin": origin}
        out[name] = {
            "description": case.description,
            "translate": [_strip(ref)]
            + [_strip(run_scene_case(case, translate=t, **kw)) for t in translations[1:]],
            "scale": [_strip(run_scene_case(case, scale=s, **kw)) for s in scales],
            "time_s": time.perf_counter() - t0,
        }
        print(f"  {name} (origin {origin}): {time.perf_counter() - t0:.1f} s", flush=True)
    return out


def far_cases(distances) -> dict:
    """Leaking pixels of every far-apart case per distance and rebasing origin."""
    return {
        name: {
            "description": case.description,
            "rows": [
                {"distance": d} | {k: run_far_case(case, d, o) for k, o in ORIGINS.items()}
                for d in distances
            ],
        }
        for name, case in FAR_CASES.items()
    }


def largest_ok(rows, key="ok"):
    """Largest translation such that it and every smaller one hold."""
    best = 0.0
    for r in rows:
        if not r[key]:
            break
        best = r["translate"]
    return best


def degenerate_rays() -> dict:
    from tests.stress.test_degenerate import RAY_CASES, _padded

    out = {}
    for name, c in RAY_CASES.items():
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            acc = jaxray.build_accel(c.vertices, c.faces)
        o, d, tm, n = _padded(c)
        h = jaxray.intersect(acc, o, d, tm)
        ref = jaxray.accel.intersect_brute(c.vertices, c.faces, o, d, tm)
        t, prim = np.asarray(h.t)[:n], np.asarray(h.prim)[:n]
        tr, pr = np.asarray(ref.t)[:n], np.asarray(ref.prim)[:n]
        out[name] = {
            "rays": n,
            "nan_t": int(np.isnan(t).sum() + np.isnan(tr).sum()),
            "nonfinite_uv": int((~np.isfinite(np.asarray(h.uv)[:n])).sum()),
            "prim_t_inconsistent": int(np.sum((prim < 0) != np.isinf(t))),
            "hits_bvh": int((prim >= 0).sum()),
            "hits_oracle": int((pr >= 0).sum()),
            "bvh_vs_oracle_prim_mismatch": int((prim != pr).sum()),
        }
    return out


def float64_comparison(spp: int = 64) -> dict:
    scene = cornell()
    img32, _ = RENDERER.render(scene, spp=spp)
    try:
        img64, bad = float64_render(scene, spp=spp)
    except Exception as e:  # noqa: BLE001 -- report precisely what blocks the float64 path
        return {
            "ok": False,
            "error": f"{type(e).__name__}: {e}"[:2000],
            "traceback": traceback.format_exc()[-3000:],
        }
    # jaxray.sampler draws the same float32 uniforms for a seed in both renders, so the difference
    # is the arithmetic's; the float32 seed-to-seed difference gives the noise scale.
    img32b, _ = RENDERER.render(scene, spp=spp, seed=1)
    return {
        "ok": True,
        "spp": spp,
        "rel_mse": rel_mse(img64, img32),
        "max_abs": float(np.abs(img64 - img32).max()),
        "noise_floor_rel_mse": rel_mse(img32b, img32),
        "mean32": float(img32.mean()),
        "mean32_seed1": float(img32b.mean()),
        "mean64": float(img64.mean()),
        "nonfinite_samples64": bad,
        "primary_hits": primary_hits_f32_vs_f64(scene),
    }


def primary_hits_f32_vs_f64(scene, n: int = 65536, seed: int = 0) -> dict:
    """Sample-exact float32 vs float64: rays from the camera to random points on random
    triangles of the scene, intersected by the float32 BVH and by the float64 BVH (same float32
    rays and vertices): hit/miss and primitive agreement, relative t difference."""
    v, f = scene.triangles()
    rng = np.random.default_rng(seed)
    tri = v.astype(np.float64)[f[rng.integers(0, len(f), n)]]
    a, b = rng.random((2, n, 1))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    target = tri[:, 0] + a * (tri[:, 1] - tri[:, 0]) + b * (tri[:, 2] - tri[:, 0])
    eye = np.asarray(scene.camera.to_world, np.float64)[:3, 3]
    o = np.broadcast_to(eye, target.shape).astype(np.float32)
    d = (target - eye).astype(np.float32)
    h32 = jaxray.intersect(jaxray.build_accel(v, f), o, d)
    t32, p32 = np.asarray(h32.t), np.asarray(h32.prim)
    with jax.enable_x64(True):
        h64 = jaxray.intersect(
            jaxray.build_accel(v.astype(np.float64), f), o.astype(np.float64), d.astype(np.float64)
        )
        t64, p64 = np.asarray(h64.t), np.asarray(h64.prim)
    both = np.isfinite(t32) & np.isfinite(t64)
    rel = np.abs(t32[both] - t64[both]) / np.maximum(t64[both], 1e-300)
    return {
        "rays": n,
        "hit_miss_disagree": int(np.sum(np.isfinite(t32) != np.isfinite(t64))),
        "prim_disagree": int(np.sum(p32 != p64)),
        "max_rel_t": float(rel.max()) if both.any() else 0.0,
        "median_rel_t": float(np.median(rel)) if both.any() else 0.0,
    }


def pathological() -> dict:
    out = {}
    for name, build in (("lights", pathological_lights), ("materials", pathological_materials)):
        prev = jax.config.jax_debug_nans
        scene = build()
        arrays = RENDERER.arrays(scene)
        jax.config.update("jax_debug_nans", True)
        try:
            img, bad = RENDERER.render(scene, spp=8, arrays=arrays)
            err = None
        except FloatingPointError as e:
            img, bad, err = None, -1, str(e)[:500]
        finally:
            jax.config.update("jax_debug_nans", prev)
        out[name] = {
            "debug_nans_error": err,
            "nonfinite_samples": bad,
            "nonfinite_pixels": None if img is None else nonfinite_pixels(img),
            "max": None if img is None else float(img.max()),
        }
    return out


def bad_inputs() -> dict:
    """Every scene file of ``tests/data/bad`` through ``jaxray.cli.main`` in-process: a clear
    error is exit code 2, one stderr line naming the file and holding its expectations, no
    traceback, no output directory."""
    import contextlib
    import io

    from jaxray.cli import main as cli_main
    from tests.test_bad_input import CORPUS, _expectations

    tried, clear, unclear = 0, 0, []
    with tempfile.TemporaryDirectory() as tmp:
        for i, path in enumerate(CORPUS):
            out = Path(tmp) / f"out{i}"
            err, std = io.StringIO(), io.StringIO()
            with contextlib.redirect_stderr(err), contextlib.redirect_stdout(std):
                try:
                    rc = cli_main(["render", str(path), "--out", str(out), "--no-progress"])
                except BaseException as e:  # noqa: BLE001 -- an escape is what is counted
                    rc = f"{type(e).__name__}: {e}"
            lines = err.getvalue().strip().splitlines()
            ok = (
                rc == 2
                and len(lines) == 1
                and path.name in lines[0]
                and all(x in lines[0] for x in _expectations(path))
                and "Traceback" not in err.getvalue()
                and not out.exists()
            )
            tried += 1
            clear += ok
            if not ok:
                unclear.append({"file": str(path), "rc": str(rc), "stderr": err.getvalue()[-500:]})
    return {"tried": tried, "clear": clear, "unclear": unclear}


def figure(path: Path, cases: dict, raw: dict) -> None:
    """Rel. MSE vs translation and scale (rebased solid, raw world coordinates dashed), and the
    leak / acne pixel counts of both."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, what, label in (
        (axes[0], "translate", "translation (scene units)"),
        (axes[1], "scale", "scale factor"),
    ):
        for k, name in enumerate(cases):
            for sweep, ls, tag in ((cases, "o-", ""), (raw, "x--", " raw")):
                rows = [
                    r for r in sweep[name][what] if r[what] != (0.0 if what == "translate" else 1.0)
                ]
                ax.loglog(
                    [r[what] for r in rows],
                    [max(r["rel_mse_vs_untransformed"], 1e-16) for r in rows],
                    ls,
                    color=f"C{k}",
                    label=name + tag,
                )
        ax.axhline(1e-3, color="k", ls="--", lw=0.8, label="1e-3")
        ax.set_xlabel(label)
        ax.set_ylabel("rel. MSE vs the untransformed render (floor 1e-16)")
        ax.legend(fontsize=6, ncol=2)
        ax.set_title(f"{what}: solid rebased, dashed raw")
    ax = axes[2]
    for sweep, ls, tag in ((cases, "-", ""), (raw, "--", " raw")):
        for k, (key, col) in enumerate(
            (
                ("closed_box", "leak_pixels"),
                ("lit_plane", "dark_pixels"),
                ("lit_plane_grazing", "dark_pixels"),
            )
        ):
            rows = [r for r in sweep[key]["translate"] if r["translate"] > 0]
            ax.semilogx(
                [r["translate"] for r in rows],
                [r[col] for r in rows],
                "o" + ls,
                color=f"C{k}",
                label=f"{key}: {col.split('_')[0]} pixels{tag}",
            )
    ax.set_xlabel("translation (scene units)")
    ax.legend(fontsize=7)
    ax.set_title("light leaks and acne")
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def _case_tables(c: dict, label: str) -> list[str]:
    """Per-magnitude tables of one sweep (``res['cases']`` or ``res['cases_raw']``)."""
    L = [
        "",
        f"## Image difference vs the untransformed render (rel. MSE), {label}",
        "",
        "| translation | " + " | ".join(c) + " |",
        "|---|" + "---|" * len(c),
    ]
    for i, r in enumerate(next(iter(c.values()))["translate"]):
        L.append(
            f"| {r['translate']:g} | "
            + " | ".join(f"{x['translate'][i]['rel_mse_vs_untransformed']:.2e}" for x in c.values())
            + " |"
        )
    L += ["", "| scale | " + " | ".join(c) + " |", "|---|" + "---|" * len(c)]
    for i, r in enumerate(next(iter(c.values()))["scale"]):
        L.append(
            f"| {r['scale']:g} | "
            + " | ".join(f"{x['scale'][i]['rel_mse_vs_untransformed']:.2e}" for x in c.values())
            + " |"
        )
    L += [
        "",
        (
            "Same seed at every magnitude, so the numbers are the transform's effect, not noise. "
            "closed_box: the untransformed render is black, so this is the absolute MSE (leaks)."
        ),
    ]
    for what, head in (("translate", "translation"), ("scale", "scale")):
        L += [
            "",
            f"## {head.capitalize()}, {label}",
            "",
            (
                f"| {head} | cornell rel. MSE | furnace mean rel. err | closed box leak px | "
                "lit plane acne px (min ratio) | grazing-lit plane acne px (min ratio) | NaN/Inf px |"
            ),
            "|---|---|---|---|---|---|---|",
        ]
        for i, r in enumerate(c["cornell"][what]):
            fu, cb = c["furnace"][what][i], c["closed_box"][what][i]
            lp, gz = c["lit_plane"][what][i], c["lit_plane_grazing"][what][i]
            nf = sum(x[what][i]["nonfinite_pixels"] for x in c.values())
            L.append(
                f"| {r[what]:g} | {r['rel_mse']:.2e} | {fu['rel_err_mean']:.2e} | "
                f"{cb['leak_pixels']} | {lp['dark_pixels']} ({lp['min_ratio']:.3f}) | "
                f"{gz['dark_pixels']} ({gz['min_ratio']:.3f}) | {nf} |"
            )
    return L


def report_md(res: dict) -> str:
    s, sr = res["summary"], res["summary_raw"]
    L = [
        "# Numerical stability stress report",
        "",
        (
            f"`python experiments/stress.py` — {res['date']}, jax {res['jax']}, {res['machine']}, "
            f"{res['time_s']:.0f} s, {res['compiles']} compiled render programs."
        ),
        "",
        "## Summary",
        "",
        (
            f"- cases run: {res['n_cases']} (scene cases x transforms, rebased and raw: "
            f"{res['n_scene_runs']}, far-apart cases x distances x origins: {res['n_far_runs']}, "
            f"degenerate ray cases: {len(res['degenerate'])}, pathological scenes: "
            f"{len(res['pathological'])}, float64: 1, bad inputs: {res['bad_inputs']['tried']})"
        ),
        f"- NaN/Inf found (goal 0): {res['nan_inf_total']}",
        (
            '- scene positions are rebased (default `scene_arrays(origin="bounds")`: relative to '
            "the centre of the scene's bounds, subtracted in float64 before the float32 cast); "
            "the raw columns switch it off (`origin=None`)"
        ),
    ]
    for tag, x in (("rebased", s), ("raw world coordinates", sr)):
        L += [
            (
                f"- {tag}: light leaks (goal 0) {x['leaks_total']} leaking pixels over all "
                "transforms"
                + (f" (from translation {x['first_leak']:g})" if x["leaks_total"] else "")
                + f"; largest translation with Cornell box rel. MSE <= 1e-3 **{x['cornell_largest_ok']:g}**"
                f" (mm), with the furnace within 1% **{x['furnace_largest_ok']:g}** (radius 1), "
                f"closed box without leaks **{x['closed_box_largest_ok']:g}**"
            ),
            (
                f"- {tag}: largest translation with rel. MSE <= 1e-3 vs the untranslated render "
                "(it and every smaller one): "
                + ", ".join(f"{k} **{v:g}**" for k, v in x["largest_within_1e-3"].items())
            ),
        ]
    L += [
        (
            f"- bad inputs tried: {res['bad_inputs']['tried']}, clear errors (exit 2, one line naming "
            f"the file and field/line, nothing written): {res['bad_inputs']['clear']}"
        ),
    ]
    L += _case_tables(res["cases"], "rebased (default)")
    L += _case_tables(res["cases_raw"], "raw world coordinates (origin=None)")
    L += [
        "",
        "## Parts of one scene far apart (leaking pixels of 64, goal 0)",
        "",
        (
            "Rebasing moves one point to the origin; what is far from it keeps the float spacing "
            "of its distance. `bounds`: the centre of the scene's bounds (default), `camera`: the "
            "camera position (pbrt-v4's camera-world space), `raw`: no rebasing."
        ),
    ]
    for name, fc in res["far"].items():
        L += [
            "",
            f"**{name}**: {fc['description']}",
            "",
            "| distance | " + " | ".join(ORIGINS) + " |",
            "|---|" + "---|" * len(ORIGINS),
        ]
        for r in fc["rows"]:
            L.append(
                f"| {r['distance']:g} | "
                + " | ".join(f"{r[k]['leak_pixels']} (max {r[k]['max']:.3g})" for k in ORIGINS)
                + " |"
            )
    L += [
        "",
        "## Degenerate rays (BVH vs brute-force oracle, float32)",
        "",
        (
            "| case | rays | NaN t | non-finite uv | prim/t inconsistent | hits BVH | hits oracle |"
            " prim mismatch |"
        ),
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, v in res["degenerate"].items():
        L.append(
            f"| {k} | {v['rays']} | {v['nan_t']} | {v['nonfinite_uv']} | "
            f"{v['prim_t_inconsistent']} | {v['hits_bvh']} | {v['hits_oracle']} | "
            f"{v['bvh_vs_oracle_prim_mismatch']} |"
        )
    p = res["pathological"]["lights"]
    q = res["pathological"]["materials"]
    L += [
        "",
        "## Pathological lights and materials under jax_debug_nans",
        "",
        (
            f"- lights: zero-area emissive triangle + needle, point lights on a wall, inside a block, "
            f"on an edge, on a corner: FloatingPointError: {p['debug_nans_error']}, non-finite "
            f"samples {p['nonfinite_samples']}, non-finite pixels {p['nonfinite_pixels']}."
        ),
        (
            f"- materials: glass sphere (TIR), dielectric of IOR exactly 1, rough dielectric and rough "
            f"conductor of roughness 1e-4, smooth conductor, a plane seen edge-on and one at ~0.6 "
            f"degrees, zero-area and needle triangles: FloatingPointError: {q['debug_nans_error']}, "
            f"non-finite samples {q['nonfinite_samples']}, non-finite pixels {q['nonfinite_pixels']}."
        ),
        "",
        f"## float32 vs float64 (Cornell box 16x16, {res['float64'].get('spp', 8)} spp)",
        "",
    ]
    f = res["float64"]
    if f["ok"]:
        L.append(
            f"The float64 path runs (scene_arrays dtype=float64 + float64 BVH under "
            f"jax.enable_x64). Same seed, same float32 uniforms (jaxray.sampler), so the "
            f"difference is the arithmetic's; the float32 seed-to-seed difference gives the "
            f"noise scale: rel. MSE f64 vs f32 {f['rel_mse']:.2e}, f32 seed 1 vs "
            f"seed 0 {f['noise_floor_rel_mse']:.2e}; image means {f['mean32']:.6f} / "
            f"{f['mean32_seed1']:.6f} (f32 seeds 0/1), {f['mean64']:.6f} (f64); non-finite "
            f"samples in f64: {f['nonfinite_samples64']}."
        )
        h = f["primary_hits"]
        L.append("")
        L.append(
            f"Sample-exact primary hits ({h['rays']} rays from the camera to random points on "
            f"random triangles, float32 vs float64 BVH on the same float32 rays): hit/miss "
            f"disagreements {h['hit_miss_disagree']}, primitive disagreements "
            f"{h['prim_disagree']}, relative t difference median {h['median_rel_t']:.1e}, max "
            f"{h['max_rel_t']:.1e}."
        )
    else:
        L.append(f"float64 render blocked: `{f['error']}`")
    L += [
        "",
        "## Notes",
        "",
        (
            "- Rebased translations are exact: the moved scene's float64 positions minus its "
            "moved bounds centre are the unmoved ones bit for bit, so every device array but "
            "`origin` is bit-identical (`tests/stress/test_rebase.py`) and so is every image."
        ),
        (
            "- Raw world coordinates: spawn offsets are Waechter & Binder integer-ULP offsets "
            "along the geometric normal (16 float spacings of each coordinate, 1/65536 near zero; "
            "`jaxray/geometry/frame.py`), but a size-1 object cannot be represented at 1e5-1e6 "
            "(spacing 0.008-0.06): the closed box leaks and the furnace gains energy there."
        ),
        (
            "- Scale 1e-4 (furnace): spawn offsets move at least 16 float spacings of the hit "
            "triangle's extent (`offset_origin`'s `extent`), so they scale with the geometry; the "
            "absolute floor 1/65536 near zero (15 % of the radius-1e-4 cavity) is left only where "
            "no triangle is at hand (radiosity patches, the photon final gather)."
        ),
        (
            "- far_lamp: shadow rays to a point light end at the light itself (not "
            "`1 - SHADOW_EPSILON` of their length), so a closed housing 1 unit around the light "
            "blocks it at every distance up to 1e6, with every origin."
        ),
        (
            "- Woop's watertight test forms products ~|x|^2 (edges) and ~|x|^3 (T): coordinates "
            "relative to the ray origin outside ~[1e-12, 1e12] give misses (never NaN)."
        ),
        "",
    ]
    return "\n".join(L)


def _summary(cases: dict) -> dict:
    leaks = [(r["translate"], r["leak_pixels"]) for r in cases["closed_box"]["translate"]]
    leaks += [(0.0, r["leak_pixels"]) for r in cases["closed_box"]["scale"]]
    return {
        "largest_within_1e-3": {
            k: largest_ok(
                [r | {"ok3": r["rel_mse_vs_untransformed"] <= 1e-3} for r in c["translate"]], "ok3"
            )
            for k, c in cases.items()
        },
        "cornell_largest_ok": largest_ok(cases["cornell"]["translate"]),
        "furnace_largest_ok": largest_ok(cases["furnace"]["translate"]),
        "closed_box_largest_ok": largest_ok(cases["closed_box"]["translate"]),
        "lit_plane_largest_ok": largest_ok(cases["lit_plane"]["translate"]),
        "leaks_total": int(sum(n for _, n in leaks)),
        "first_leak": min([t for t, n in leaks if n] or [0.0]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--quick", action="store_true", help="4 translations, 3 far-apart distances")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    translations = QUICK if args.quick else SWEEP
    print("scene cases", flush=True)
    cases = sweep_cases(translations, SCALES)
    raw = sweep_cases(translations, SCALES, origin=None)
    print("far-apart cases", flush=True)
    far = far_cases(FAR_DISTANCES[::2] if args.quick else FAR_DISTANCES)
    print("degenerate rays", flush=True)
    deg = degenerate_rays()
    print("pathological lights and materials", flush=True)
    path = pathological()
    print("float64", flush=True)
    f64 = float64_comparison()
    print("bad inputs", flush=True)
    bad = bad_inputs()
    sweeps = [r for cs in (cases, raw) for c in cs.values() for r in c["translate"] + c["scale"]]
    far_rows = [r[k] for fc in far.values() for r in fc["rows"] for k in ORIGINS]
    nan_inf = sum(r["nonfinite_pixels"] + r["nonfinite_samples"] for r in sweeps + far_rows)
    nan_inf += sum(v["nan_t"] + v["nonfinite_uv"] for v in deg.values())
    nan_inf += sum(
        abs(p["nonfinite_samples"] or 0) + (p["nonfinite_pixels"] or 0) for p in path.values()
    )
    res = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "jax": jax.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, {len(jax.devices())} devices",
        "load_avg": os.getloadavg(),
        "cases": cases,
        "cases_raw": raw,
        "summary": _summary(cases),
        "summary_raw": _summary(raw),
        "far": far,
        "degenerate": deg,
        "pathological": path,
        "bad_inputs": bad,
        "float64": f64,
        "nan_inf_total": int(nan_inf),
        "n_scene_runs": len(sweeps),
        "n_far_runs": len(far_rows),
        "compiles": RENDERER.compiles,
    }
    res["n_cases"] = (
        res["n_scene_runs"] + res["n_far_runs"] + len(deg) + len(path) + 1 + bad["tried"]
    )
    res["time_s"] = time.perf_counter() - t0
    write_json(out / "stress.json", res)
    _atomic_write_text(out / "stress.md", report_md(res))
    figure(out / "stress_translation.png", cases, raw)
    print(f"wrote {out}/stress.json, stress.md, stress_translation.png in {res['time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
