"""Numerical stability stress report: translation/scale sweeps of every scene case in
``tests.stress.SCENE_CASES``, degenerate-ray cases, pathological lights, float32 vs float64.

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


def float64_comparison() -> dict:
    scene = cornell()
    img32, _ = RENDERER.render(scene, spp=8)
    try:
        img64, bad = float64_render(scene, spp=8)
    except Exception as e:  # noqa: BLE001 -- report precisely what blocks the float64 path
        return {
            "ok": False,
            "error": f"{type(e).__name__}: {e}"[:2000],
            "traceback": traceback.format_exc()[-3000:],
        }
    # Under x64 jax.random.uniform draws float64 numbers with different bits, so the same seed is a
    # different sample set: compare against the float32 seed-to-seed noise floor.
    img32b, _ = RENDERER.render(scene, spp=8, seed=1)
    return {
        "ok": True,
        "rel_mse": rel_mse(img64, img32),
        "max_abs": float(np.abs(img64 - img32).max()),
        "noise_floor_rel_mse": rel_mse(img32b, img32),
        "mean32": float(img32.mean()),
        "mean32_seed1": float(img32b.mean()),
        "mean64": float(img64.mean()),
        "nonfinite_samples64": bad,
    }


def pathological() -> dict:
    prev = jax.config.jax_debug_nans
    scene = pathological_lights()
    arrays = RENDERER.arrays(scene)
    jax.config.update("jax_debug_nans", True)
    try:
        img, bad = RENDERER.render(scene, spp=8, arrays=arrays)
        err = None
    except FloatingPointError as e:
        img, bad, err = None, -1, str(e)[:500]
    finally:
        jax.config.update("jax_debug_nans", prev)
    return {
        "debug_nans_error": err,
        "nonfinite_samples": bad,
        "nonfinite_pixels": None if img is None else nonfinite_pixels(img),
        "max": None if img is None else float(img.max()),
    }


def figure(path: Path, cases: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    ax = axes[0]
    for name, key in (("cornell", "rel_mse"), ("furnace", "rel_err_mean")):
        rows = [r for r in cases[name]["translate"] if r["translate"] > 0]
        ax.loglog(
            [r["translate"] for r in rows],
            [max(r[key], 1e-12) for r in rows],
            "o-",
            label=f"{name}: {key}",
        )
    ax.axhline(1e-3, color="k", ls="--", lw=0.8, label="1e-3")
    ax.set_xlabel("translation (scene units)")
    ax.set_ylabel("error vs untranslated / analytic")
    ax.legend(fontsize=8)
    ax.set_title("float32 scenes moved away from the origin")
    ax = axes[1]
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
        f"`python experiments/stress.py` — {res['date']}, jax {res['jax']}, {res['machine']}, "
        f"{res['time_s']:.0f} s, {res['compiles']} compiled render programs.",
        "",
        "## Summary",
        "",
        f"- cases run: {res['n_cases']} (scene cases x transforms: {res['n_scene_runs']}, "
        f"degenerate ray cases: {len(res['degenerate'])})",
        f"- NaN/Inf found (goal 0): {res['nan_inf_total']}",
        f"- light leaks found (goal 0): {res['leaks_total']} leaking pixels over all transforms "
        f"(all at translations >= {res['first_leak']:g})"
        if res["leaks_total"]
        else "- light leaks found (goal 0): 0",
        f"- largest translation with Cornell box rel. MSE <= 1e-3: **{res['cornell_largest_ok']:g}**"
        " (mm)",
        f"- largest translation with the furnace within 1% of analytic: "
        f"**{res['furnace_largest_ok']:g}** (cavity radius 1)",
        "",
        "## Translation (rel. MSE = sum (x-y)^2 / sum y^2 vs the untranslated render, same seed)",
        "",
        "| translation | cornell rel. MSE | furnace mean rel. err | closed box leak px | "
        "lit plane acne px (min ratio) | grazing-lit plane acne px (min ratio) | NaN/Inf px |",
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
        "| scale | cornell rel. MSE | furnace mean rel. err | closed box leak px |"
        " lit plane acne px | grazing-lit plane acne px | NaN/Inf px |",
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
        "| case | rays | NaN t | non-finite uv | prim/t inconsistent | hits BVH | hits oracle |"
        " prim mismatch |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, v in res["degenerate"].items():
        L.append(
            f"| {k} | {v['rays']} | {v['nan_t']} | {v['nonfinite_uv']} | "
            f"{v['prim_t_inconsistent']} | {v['hits_bvh']} | {v['hits_oracle']} | "
            f"{v['bvh_vs_oracle_prim_mismatch']} |"
        )
    p = res["pathological_lights"]
    L += [
        "",
        "## Pathological lights under jax_debug_nans",
        "",
        f"zero-area emissive triangle + needle, point lights on a wall, inside a block, on an edge,"
        f" on a corner: FloatingPointError: {p['debug_nans_error']}, non-finite samples "
        f"{p['nonfinite_samples']}, non-finite pixels {p['nonfinite_pixels']}.",
        "",
        "## float32 vs float64 (Cornell box 16x16, 8 spp, same seed)",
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
            f"samples in f64: {f['nonfinite_samples64']}. A sample-exact comparison needs "
            f"float32 random numbers in the float64 render (integrators/path.py _uniforms)."
        )
    else:
        L.append(f"float64 render blocked: `{f['error']}`")
    L += [
        "",
        "## Notes",
        "",
        "- Spawn offsets are `RAY_EPSILON * (1 + max|p|)` (~8.9e-5 |p|, Mitsuba's rule): geometry "
        "thinner than that relative to its distance from the origin (floor ~8.9e-5 units) is "
        f"tunnelled; this is what lets light into the closed box (half-size 1) from translation "
        f"{res['first_leak']:g} and biases the radius-1 furnace beyond {res['furnace_largest_ok']:g}"
        " (and at scale 1e-4), not the watertight triangle test (0 misses on closed meshes).",
        "- Woop's watertight test forms products ~|x|^2 (edges) and ~|x|^3 (T): coordinates "
        "relative to the ray origin outside ~[1e-12, 1e12] give misses (never NaN).",
        "- Known bugs (xfail(strict=True) in tests/stress): see the test reasons.",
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
    print("pathological lights", flush=True)
    path = pathological()
    print("float64", flush=True)
    f64 = float64_comparison()
    leaks = [(r["translate"], r["leak_pixels"]) for r in cases["closed_box"]["translate"]]
    leaks += [(0.0, r["leak_pixels"]) for r in cases["closed_box"]["scale"]]
    nan_inf = sum(
        r["nonfinite_pixels"] + r["nonfinite_samples"]
        for c in cases.values()
        for r in c["translate"] + c["scale"]
    )
    nan_inf += sum(v["nan_t"] + v["nonfinite_uv"] for v in deg.values())
    nan_inf += (path["nonfinite_samples"] or 0) + (path["nonfinite_pixels"] or 0)
    res = {
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "jax": jax.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} CPUs, {len(jax.devices())} devices",
        "load_avg": os.getloadavg(),
        "cases": cases,
        "degenerate": deg,
        "pathological_lights": path,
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
    res["n_cases"] = res["n_scene_runs"] + len(deg) + 2
    res["time_s"] = time.perf_counter() - t0
    write_json(out / "stress.json", res)
    _atomic_write_text(out / "stress.md", report_md(res))
    figure(out / "stress_translation.png", cases)
    print(f"wrote {out}/stress.json, stress.md, stress_translation.png in {res['time_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
