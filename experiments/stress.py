"""Numerical stability stress report: translation/scale sweeps of every scene case in
``tests.stress.SCENE_CASES`` (image difference vs the untransformed render per magnitude),
degenerate-ray cases, pathological lights and materials under ``jax_debug_nans``, float32 vs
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
    RENDERER,
    SCALES,
    SCENE_CASES,
    cornell,
    float64_render,
    nonfinite_pixels,
    pathological_lights,
    pathological_materials,
    rel_mse,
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


def sweep_cases(translations, scales) -> dict:
    out = {}
    for name, case in SCENE_CASES.items():
        t0 = time.perf_counter()
        ref = run_scene_case(case)
        rows = [_strip(ref)]
        for tr in translations[1:]:
            rows.append(_strip(run_scene_case(case, translate=tr, reference=ref["_image"])))
        srows = [_strip(run_scene_case(case, scale=s, reference=ref["_image"])) for s in scales]
        out[name] = {
            "description": case.description,
            "translate": rows,
            "scale": srows,
            "time_s": time.perf_counter() - t0,
        }
        print(f"  {name}: {time.perf_counter() - t0:.1f} s", flush=True)
    return out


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
    # Under x64 jax.random.uniform draws float64 numbers with different bits, so the same seed is a
    # different sample set: compare against the float32 seed-to-seed noise floor.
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


def figure(path: Path, cases: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    for ax, what, label in (
        (axes[0], "translate", "translation (scene units)"),
        (axes[1], "scale", "scale factor"),
    ):
        for name, c in cases.items():
            rows = [r for r in c[what] if r[what] != (0.0 if what == "translate" else 1.0)]
            ax.loglog(
                [r[what] for r in rows],
                [max(r["rel_mse_vs_untransformed"], 1e-16) for r in rows],
                "o-",
                label=name,
            )
        ax.axhline(1e-3, color="k", ls="--", lw=0.8, label="1e-3")
        ax.set_xlabel(label)
        ax.set_ylabel("rel. MSE vs the untransformed render")
        ax.legend(fontsize=7)
        ax.set_title(f"float32 scenes, {what}")
    ax = axes[2]
    rows = [r for r in cases["closed_box"]["translate"] if r["translate"] > 0]
    ax.semilogx(
        [r["translate"] for r in rows],
        [r["leak_pixels"] for r in rows],
        "o-",
        label="closed box: leaking pixels",
    )
    for key, mk in (("lit_plane", "s-"), ("lit_plane_grazing", "^--")):
        rows = [r for r in cases[key]["translate"] if r["translate"] > 0]
        ax.semilogx(
            [r["translate"] for r in rows],
            [r["dark_pixels"] for r in rows],
            mk,
            label=f"{key}: acne pixels",
        )
    ax.set_xlabel("translation (scene units)")
    ax.legend(fontsize=8)
    ax.set_title("light leaks and acne")
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".png")
    os.close(fd)
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    os.replace(tmp, path)


def report_md(res: dict) -> str:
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
            f"- cases run: {res['n_cases']} (scene cases x transforms: {res['n_scene_runs']}, "
            f"degenerate ray cases: {len(res['degenerate'])}, pathological scenes: "
            f"{len(res['pathological'])}, float64: 1, bad inputs: {res['bad_inputs']['tried']})"
        ),
        f"- NaN/Inf found (goal 0): {res['nan_inf_total']}",
        f"- light leaks found (goal 0): {res['leaks_total']} leaking pixels over all transforms "
        f"(all at translations >= {res['first_leak']:g})"
        if res["leaks_total"]
        else "- light leaks found (goal 0): 0",
        (
            f"- largest translation with Cornell box rel. MSE <= 1e-3: **{res['cornell_largest_ok']:g}**"
            " (mm)"
        ),
        (
            f"- largest translation with the furnace within 1% of analytic: "
            f"**{res['furnace_largest_ok']:g}** (cavity radius 1)"
        ),
        "- largest translation with rel. MSE <= 1e-3 vs the untranslated render (it and every "
        "smaller one): "
        + ", ".join(f"{k} **{v:g}**" for k, v in res["largest_within_1e-3"].items()),
        (
            f"- bad inputs tried: {res['bad_inputs']['tried']}, clear errors (exit 2, one line naming "
            f"the file and field/line, nothing written): {res['bad_inputs']['clear']}"
        ),
        "",
        "## Image difference vs the untransformed render (rel. MSE), per magnitude",
        "",
        "| translation | " + " | ".join(res["cases"]) + " |",
        "|---|" + "---|" * len(res["cases"]),
    ]
    for i, r in enumerate(next(iter(res["cases"].values()))["translate"]):
        L.append(
            f"| {r['translate']:g} | "
            + " | ".join(
                f"{c['translate'][i]['rel_mse_vs_untransformed']:.2e}"
                for c in res["cases"].values()
            )
            + " |"
        )
    L += ["", "| scale | " + " | ".join(res["cases"]) + " |", "|---|" + "---|" * len(res["cases"])]
    for i, r in enumerate(next(iter(res["cases"].values()))["scale"]):
        L.append(
            f"| {r['scale']:g} | "
            + " | ".join(
                f"{c['scale'][i]['rel_mse_vs_untransformed']:.2e}" for c in res["cases"].values()
            )
            + " |"
        )
    L += [
        "",
        (
            "Same seed at every magnitude, so the numbers are the transform's effect, not noise. "
            "closed_box: the untransformed render is black, so this is the absolute MSE (leaks)."
        ),
        "",
        "## Translation (rel. MSE = sum (x-y)^2 / sum y^2 vs the untranslated render, same seed)",
        "",
        (
            "| translation | cornell rel. MSE | furnace mean rel. err | closed box leak px | "
            "lit plane acne px (min ratio) | grazing-lit plane acne px (min ratio) | NaN/Inf px |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    c = res["cases"]
    for i, r in enumerate(c["cornell"]["translate"]):
        fu, cb, lp = (
            c["furnace"]["translate"][i],
            c["closed_box"]["translate"][i],
            c["lit_plane"]["translate"][i],
        )
        gz = c["lit_plane_grazing"]["translate"][i]
        nf = sum(x["translate"][i]["nonfinite_pixels"] for x in c.values())
        L.append(
            f"| {r['translate']:g} | {r['rel_mse']:.2e} | {fu['rel_err_mean']:.2e} | "
            f"{cb['leak_pixels']} | {lp['dark_pixels']} ({lp['min_ratio']:.3f}) | "
            f"{gz['dark_pixels']} ({gz['min_ratio']:.3f}) | {nf} |"
        )
    L += [
        "",
        "## Scale",
        "",
        (
            "| scale | cornell rel. MSE | furnace mean rel. err | closed box leak px |"
            " lit plane acne px | grazing-lit plane acne px | NaN/Inf px |"
        ),
        "|---|---|---|---|---|---|---|",
    ]
    for i, r in enumerate(c["cornell"]["scale"]):
        fu, cb, lp = (
            c["furnace"]["scale"][i],
            c["closed_box"]["scale"][i],
            c["lit_plane"]["scale"][i],
        )
        gz = c["lit_plane_grazing"]["scale"][i]
        nf = sum(x["scale"][i]["nonfinite_pixels"] for x in c.values())
        L.append(
            f"| {r['scale']:g} | {r['rel_mse']:.2e} | {fu['rel_err_mean']:.2e} | "
            f"{cb['leak_pixels']} | {lp['dark_pixels']} | {gz['dark_pixels']} | {nf} |"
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
            f"jax.enable_x64). Same seed is NOT the same sample set (jax.random.uniform draws "
            f"different float64 numbers under x64), so the difference is compared with the "
            f"float32 seed-to-seed noise: rel. MSE f64 vs f32 {f['rel_mse']:.2e}, f32 seed 1 vs "
            f"seed 0 {f['noise_floor_rel_mse']:.2e}; image means {f['mean32']:.6f} / "
            f"{f['mean32_seed1']:.6f} (f32 seeds 0/1), {f['mean64']:.6f} (f64); non-finite "
            f"samples in f64: {f['nonfinite_samples64']}. A sample-exact render comparison needs "
            f"float32 random numbers in the float64 render (integrators/path.py _uniforms)."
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
            "- Spawn offsets are Waechter & Binder integer-ULP offsets along the geometric normal "
            "(16 float spacings of each coordinate, 1/65536 near zero; `jaxray/geometry/frame.py`): "
            "a wall thinner than 16 spacings of its coordinates is tunnelled (the half-size-1 box is "
            "64 spacings thick at 3e5). Leaks that remain at >= 1e5 come from hit points interpolated "
            "a spacing past a box edge and from the point light 0.01 outside the wall, which rounds "
            "onto the wall in float32 beyond ~1.3e5."
        ),
        (
            "- The furnace error from ~1e4 (and at scale 1e-4) is the light end of shadow rays: they "
            "stop at `1 - SHADOW_EPSILON` of the segment but the light sample is not offset off the "
            "emitter, so short segments far from the origin are blocked by the emitter itself "
            "(measured: SHADOW_EPSILON 1e-2 brings 1e4 to 0.09%); fix in path.py: offset the light "
            "sample with offset_origin(y, n_light, p - y)."
        ),
        (
            "- Woop's watertight test forms products ~|x|^2 (edges) and ~|x|^3 (T): coordinates "
            "relative to the ray origin outside ~[1e-12, 1e12] give misses (never NaN)."
        ),
        (
            "- Known bug (xfail(strict=True) in tests/stress/test_debug_nans.py): BVH leaf "
            "references bit-cast into the float node rows are NaN patterns, so building a scene "
            "under jax_debug_nans raises (traversal runs clean)."
        ),
        "",
    ]
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results")
    ap.add_argument("--quick", action="store_true", help="4 translations only")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    translations = QUICK if args.quick else SWEEP
    print("scene cases", flush=True)
    cases = sweep_cases(translations, SCALES)
    print("degenerate rays", flush=True)
    deg = degenerate_rays()
    print("pathological lights and materials", flush=True)
    path = pathological()
    print("float64", flush=True)
    f64 = float64_comparison()
    print("bad inputs", flush=True)
    bad = bad_inputs()
    leaks = [(r["translate"], r["leak_pixels"]) for r in cases["closed_box"]["translate"]]
    leaks += [(0.0, r["leak_pixels"]) for r in cases["closed_box"]["scale"]]
    nan_inf = sum(
        r["nonfinite_pixels"] + r["nonfinite_samples"]
        for c in cases.values()
        for r in c["translate"] + c["scale"]
    )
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
        "degenerate": deg,
        "pathological": path,
        "bad_inputs": bad,
        "largest_within_1e-3": {
            k: largest_ok(
                [r | {"ok3": r["rel_mse_vs_untransformed"] <= 1e-3} for r in c["translate"]], "ok3"
            )
            for k, c in cases.items()
        },
        "float64": f64,
        "cornell_largest_ok": largest_ok(cases["cornell"]["translate"]),
        "furnace_largest_ok": largest_ok(cases["furnace"]["translate"]),
        "closed_box_largest_ok": largest_ok(cases["closed_box"]["translate"]),
        "lit_plane_largest_ok": largest_ok(cases["lit_plane"]["translate"]),
        "nan_inf_total": int(nan_inf),
        "leaks_total": int(sum(n for _, n in leaks)),
        "first_leak": min([t for t, n in leaks if n] or [0.0]),
        "n_scene_runs": sum(len(c["translate"]) + len(c["scale"]) for c in cases.values()),
        "compiles": RENDERER.compiles,
    }
    res["n_cases"] = res["n_scene_runs"] + len(deg) + len(path) + 1 + bad["tried"]
    res["time_s"] = time.perf_counter() - t0
    write_json(out / "stress.json", res)
    _atomic_write_text(out / "stress.md", report_md(res))
    figure(out / "stress_translation.png", cases)
    print(f"wrote {out}/stress.json, stress.md, stress_translation.png in {res['time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
