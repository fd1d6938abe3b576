"""Acceleration-structures study: every structure on every mesh, one command.

    python experiments/structures.py --out results/structures [--config FILE] [--quick | --full]

``--quick`` (the config's ``quick:`` overrides) is a few-minute check on a small mesh; the
default is the config's top level (minutes); ``--full`` (``full:``) is the issue's sweep: the
Stanford models and real meshes subdivided to ~1M, ~4M and >= 10M triangles (hours).

For each mesh (Stanford models from the data folder, and real meshes refined by 1-to-4 midpoint
subdivision, named ``<base>-sub<k>`` and saying so in ``mesh_note``) and each structure
(``jaxray.accel`` kinds and configured variants) one row, a *cell*:

* build: time, ``nbytes`` and bytes/triangle, the structure's statistics (SAH cost, HBVH
  tightness and hierarchy cost next to the plain BVH's, ...), peak RSS after the build;
* traversal: Mrays/s for coherent camera rays, incoherent rays and shadow rays (best of ``reps``,
  compile reported apart), all host devices (``intersect_sharded``; camera rays with
  ``coherent=True``: packets for the binary BVH);
* node and triangle tests per ray (``jaxray.accel.counting.traversal_counts``, a host replay of
  the traversal, on a random subsample of ``rays.counts`` rays of every set);
* agreement with the brute-force oracle on a sample of every ray set (closest-hit face ids,
  hit/miss, any-hit) and, over all rays, with the ``bvh`` row (a digest of the face ids);
* render: time of a path-traced frame of the Cornell box with the model inside (compile apart).

Reference columns on the same rays in the same run (``peers:``): Mitsuba 3 ``llvm_ad_rgb``
(``scene.ray_intersect`` / ``ray_test`` on its own thread pool, and the same Cornell-box frame
through ``jaxray.interop.to_mitsuba``) and Intel Embree 4 through ``embreex`` (one thread, one
``rtcIntersect1`` per ray). Cells beyond a structure's ``max_triangles`` (memory / time budget)
and cells that run out of memory are recorded as skipped with the reason.

A last part compares quadtree adaptive sampling (``jaxray.adaptive``) with uniform sampling on
the Cornell box: samples saved, and relMSE against a high-spp reference at equal time and equal
samples.

Outputs under ``--out`` (every file written atomically): ``rows/<key>.json`` one per finished
cell, keyed by a hash of everything that determines it (rerunning skips finished cells: the study
is resumable), ``structures.json`` / ``structures.csv`` (tidy, one row per mesh x structure),
``adaptive.json``, and figures ``build_time.png`` / ``render_time.png`` (grouped bars per mesh,
as the thesis's Figures 4.15 / 4.16), ``tests_per_ray.png`` (node and triangle tests per ray),
``vs_triangles.png`` (build time, render time, Mrays/s and bytes/triangle against the triangle
count, log axes). Timings on a loaded machine are noisy: compare ratios within one run.
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import gc
import hashlib
import io
import json
import math
import os
import pathlib
import platform
import resource
import sys
import time
from functools import partial

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "experiments"))

import jax
import jax.numpy as jnp
import yaml
from _common import benchmark_rays
from _machine import cpu_info

import jaxray  # noqa: F401  (sets up host devices before JAX initialises)
from jaxray._errors import ConfigError
from jaxray.accel import (
    ACCEL_KINDS,
    build_accel,
    intersect_brute,
    intersect_sharded,
    occluded_brute,
    occluded_sharded,
)
from jaxray.accel.counting import COUNT_KEYS, traversal_counts
from jaxray.adaptive import render_adaptive
from jaxray.data import data_path
from jaxray.io import atomic_path, write_json
from jaxray.metrics import relmse
from jaxray.render import render
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.builtin import builtin_scene
from jaxray.scene.description import Material, Shape

DEFAULT_CONFIG = ROOT / "configs" / "experiments" / "structures.yaml"
#: Bump when a row's meaning changes (it is part of every row key).
ROW_VERSION = 3
RAY_SETS = ("coherent", "incoherent", "shadow")
MODES = ("quick", "full")

_TOP = ("description", "meshes", "subdivided", "accels", "accel_options", "variants",
        "max_triangles", "rays", "render", "adaptive", "peers", *MODES)  # fmt: skip
_RAYS = ("coherent_width", "incoherent", "oracle", "oracle_max_triangles", "counts", "reps",
         "seed")  # fmt: skip
_RENDER = ("width", "height", "spp", "spp_per_pass", "max_depth", "model_height_mm")
_ADAPTIVE = ("width", "height", "threshold", "spp_max", "spp_per_pass", "min_spp", "max_tile",
             "min_tile", "reference_spp", "max_depth")  # fmt: skip
PEERS = ("mitsuba", "embree")


# ----------------------------------------------------------------------------------- config
def _need(cond, path, field, expected):
    if not cond:
        raise ConfigError(f"{path}: {field}: expected {expected}")


def _check_block(cfg, name, keys, path, numeric=True):
    blk = cfg.get(name)
    _need(isinstance(blk, dict), path, name, f"a mapping with keys {', '.join(keys)}")
    for k in keys:
        _need(k in blk, path, f"{name}.{k}", "a value (missing)")
        if numeric:
            v = blk[k]
            _need(
                isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0,
                path,
                f"{name}.{k}",
                f"a non-negative number, got {v!r}",
            )
    extra = set(blk) - set(keys)
    _need(not extra, path, name, f"only the keys {', '.join(keys)}; unknown: {sorted(extra)}")


def load_config(path: pathlib.Path, mode: str | None = None) -> dict:
    """The study's settings: the config's top level, with ``mode``'s block (``"quick"`` or
    ``"full"``) replacing the top-level keys it names."""
    try:
        cfg = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file does not exist") from None
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: malformed YAML: {e}") from None
    _need(isinstance(cfg, dict), path, "<top>", "a mapping")
    unknown = set(cfg) - set(_TOP)
    _need(
        not unknown, path, "<top>", f"only the keys {', '.join(_TOP)}; unknown: {sorted(unknown)}"
    )
    for m in MODES:
        over = cfg.get(m) or {}
        _need(isinstance(over, dict), path, m, "a mapping of top-level keys to replace")
        bad = set(over) - (set(_TOP) - set(MODES))
        _need(not bad, path, m, f"top-level keys only; unknown: {sorted(bad)}")
    if mode is not None:
        _need(mode in MODES, path, "<mode>", f"one of {MODES}, got {mode!r}")
        cfg = {**cfg, **copy.deepcopy(cfg.get(mode) or {})}
    for m in MODES:
        cfg.pop(m, None)
    for i, m in enumerate(cfg.get("meshes") or []):
        _need(
            isinstance(m, dict) and set(m) == {"name", "file"},
            path,
            f"meshes[{i}]",
            "{name: ..., file: <path in the data folder>}",
        )
    names = [m["name"] for m in cfg.get("meshes") or []]
    _need(len(set(names)) == len(names), path, "meshes", f"unique names, got {names}")
    for i, s in enumerate(cfg.get("subdivided") or []):
        _need(
            isinstance(s, dict) and set(s) == {"base", "target_triangles"},
            path,
            f"subdivided[{i}]",
            "{base: <mesh name>, target_triangles: N}",
        )
        _need(
            s["base"] in names, path, f"subdivided[{i}].base", f"one of {names}, got {s['base']!r}"
        )
        _need(
            isinstance(s["target_triangles"], int) and s["target_triangles"] > 0,
            path,
            f"subdivided[{i}].target_triangles",
            "a positive integer",
        )
    acc = cfg.get("accels", "all")
    if acc == "all":  # every structure; "auto" only picks one of them
        acc = [k for k in ACCEL_KINDS if k != "auto"]
    _need(
        isinstance(acc, list) and all(a in ACCEL_KINDS for a in acc),
        path,
        "accels",
        f"'all' or a list of {list(ACCEL_KINDS)}, got {acc!r}",
    )
    cfg["accels"] = acc
    opts = cfg.get("accel_options") or {}
    _need(
        isinstance(opts, dict)
        and all(k in ACCEL_KINDS and isinstance(v, dict) for k, v in opts.items()),
        path,
        "accel_options",
        f"a mapping from a kind in {list(ACCEL_KINDS)} to its build options",
    )
    cfg["accel_options"] = opts
    variants = cfg.get("variants") or []
    for i, v in enumerate(variants):
        _need(
            isinstance(v, dict)
            and set(v) <= {"name", "kind", "options"}
            and "name" in v
            and v.get("kind") in ACCEL_KINDS,
            path,
            f"variants[{i}]",
            f"{{name: ..., kind: <one of {list(ACCEL_KINDS)}>, options: {{...}}}}",
        )
    cfg["variants"] = variants
    lim = cfg.get("max_triangles") or {}
    _need(
        isinstance(lim, dict)
        and all(
            k in ACCEL_KINDS and isinstance(v, int) and not isinstance(v, bool) and v > 0
            for k, v in lim.items()
        ),
        path,
        "max_triangles",
        f"a mapping from a kind in {list(ACCEL_KINDS)} to a positive triangle count",
    )
    cfg["max_triangles"] = lim
    _check_block(cfg, "rays", _RAYS, path)
    _check_block(cfg, "render", _RENDER, path)
    _check_block(cfg, "adaptive", _ADAPTIVE, path)
    peers = cfg.get("peers") or []
    _need(
        isinstance(peers, list) and set(peers) <= set(PEERS),
        path,
        "peers",
        f"a list of {list(PEERS)}",
    )
    cfg["peers"] = peers
    return cfg


def peak_rss_gib() -> float:
    """Peak resident memory of this process so far (GiB): rows run in order, so a row's value
    bounds what it needed (meshes, rays, builds and traversal of every earlier row included)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # ru_maxrss: KiB on Linux


def row_key(*parts) -> str:
    blob = json.dumps([ROW_VERSION, *parts], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------- meshes
def load_meshes(cfg) -> tuple[list[dict], list[str]]:
    import trimesh

    meshes, notes, base = [], [], {}
    for m in cfg["meshes"]:
        p = data_path(*pathlib.PurePosixPath(m["file"]).parts)
        if not p.is_file():
            notes.append(f"mesh {m['name']}: {p} not found, skipped")
            continue
        tm = trimesh.load(p, process=False, force="mesh")
        V, F = np.asarray(tm.vertices, np.float32), np.asarray(tm.faces, np.int64)
        base[m["name"]] = (V, F, str(m["file"]))
        meshes.append(
            {
                "name": m["name"],
                "source": str(m["file"]),
                "subdivisions": 0,
                "n_triangles": len(F),
                "V": V,
                "F": F,
            }
        )
    for s in cfg.get("subdivided") or []:
        if s["base"] not in base:
            notes.append(f"subdivided {s['base']}: base mesh missing, skipped")
            continue
        V, F, src = base[s["base"]]
        k = max(0, math.ceil(math.log(s["target_triangles"] / len(F), 4)))
        Vs, Fs = V.astype(np.float64), F
        for _ in range(k):
            Vs, Fs = trimesh.remesh.subdivide(Vs, Fs)
        meshes.append(
            {
                "name": f"{s['base']}-sub{k}",
                "source": src,
                "subdivisions": k,
                "note": f"subdivided from {src} by trimesh 1-to-4 midpoint subdivision "
                f"({k}x trimesh.remesh.subdivide): a real mesh, refined",
                "n_triangles": len(Fs),
                "V": np.asarray(Vs, np.float32),
                "F": np.asarray(Fs, np.int64),
            }
        )
    return meshes, notes


def _timed(fn, *args, reps):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn(*args))
    first = time.perf_counter() - t0
    best = math.inf
    for _ in range(max(1, reps)):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, max(first - best, 0.0), out


_F_INT = jax.jit(intersect_sharded)
#: camera rays in pixel order: the packet traversal where the structure has one (binary BVH)
_F_COH = jax.jit(partial(intersect_sharded, coherent=True))
_F_OCC = jax.jit(occluded_sharded)


def cornell_with(V, F, render_cfg, kind):
    """The Cornell box (blocks removed) with the model scaled to ``model_height_mm`` standing on
    the floor in the middle, seen at ``width x height``."""
    sc = builtin_scene("cornell-box")
    lo, hi = V.min(0).astype(np.float64), V.max(0).astype(np.float64)
    s = render_cfg["model_height_mm"] / max(hi[1] - lo[1], 1e-12)
    Vw = (V - (lo + hi) / 2) * s
    Vw[:, 1] -= Vw[:, 1].min()
    Vw += np.array([278.0, 0.0, 280.0])
    shapes = tuple(x for x in sc.shapes if x.name not in ("cbox_smallbox", "cbox_largebox"))
    model = Shape(
        name="model", vertices=Vw.astype(np.float32), faces=F.astype(np.int32), material="model"
    )
    mats = dict(sc.materials, model=Material(reflectance=(0.8, 0.8, 0.8), two_sided=True))
    cam = dataclasses.replace(
        sc.camera, width=int(render_cfg["width"]), height=int(render_cfg["height"])
    )
    integ = dataclasses.replace(
        sc.integrator,
        max_depth=int(render_cfg["max_depth"]),
        spp_per_pass=int(render_cfg["spp_per_pass"]),
    )
    return sc.replace(
        shapes=shapes + (model,),
        materials=mats,
        camera=cam,
        integrator=integ,
        accel=kind,
        source=f"<cornell box with a {len(F)}-triangle model>",
    )


def _digest(a) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()[:16]


class MeshRays:
    """The rays of one mesh and what every cell of the mesh shares: the oracle's answers on the
    ``oracle`` subsample (computed once, on first use) and the ``counts`` subsample."""

    def __init__(self, mesh, rc):
        self.V, self.F = mesh["V"], mesh["F"]
        self.rays = benchmark_rays(
            self.V, int(rc["coherent_width"]), int(rc["incoherent"]), int(rc["seed"])
        )
        rng = np.random.default_rng(int(rc["seed"]) + 1)
        pick = lambda n, k: np.sort(rng.choice(n, size=min(int(k), n), replace=False))
        self.oracle_idx = {k: pick(len(v[0]), rc["oracle"]) for k, v in self.rays.items()}
        self.count_idx = {k: pick(len(v[0]), rc["counts"]) for k, v in self.rays.items()}
        self.check = len(self.F) <= rc["oracle_max_triangles"]
        self._oracle = {}

    def oracle(self, set_name):
        """Brute-force answers on the oracle subsample: face ids (closest hit) or occlusion."""
        if set_name not in self._oracle:
            sub = self.oracle_idx[set_name]
            r = self.rays[set_name]
            if set_name == "shadow":
                ans = np.asarray(occluded_brute(self.V, self.F, *(x[sub] for x in r)))
            else:
                ans = np.asarray(intersect_brute(self.V, self.F, r[0][sub], r[1][sub]).prim)
            self._oracle[set_name] = ans
        return self._oracle[set_name]

    def agreement(self, set_name, answer):
        """Agreement of a full-set ``answer`` (face ids, -1 = miss; or occlusion flags) with the
        oracle on its subsample."""
        sub = self.oracle_idx[set_name]
        ref, mine = self.oracle(set_name), np.asarray(answer)[sub]
        if set_name == "shadow":
            return {"n": len(sub), "occluded_agree": float(np.mean(mine == ref))}
        return {
            "n": len(sub),
            "prim_agree": float(np.mean(mine == ref)),
            "hit_miss_agree": float(np.mean((mine >= 0) == (ref >= 0))),
        }


def _traversal(row, acc, mr: MeshRays, rc):
    """Timed traversal of every ray set, oracle agreement, face-id digests, and the host replay's
    node and triangle tests per ray on the counts subsample (brute force: no nodes, every
    triangle)."""
    agree, counts = {}, {}
    for set_name in RAY_SETS:
        r = mr.rays[set_name]
        fn = {"shadow": _F_OCC, "coherent": _F_COH}.get(set_name, _F_INT)
        t, comp, out = _timed(fn, acc, *(jnp.asarray(x) for x in r), reps=rc["reps"])
        row[f"{set_name}_mrays_s"] = len(r[0]) / t / 1e6
        row[f"{set_name}_compile_s"] = comp
        ans = np.asarray(out) if set_name == "shadow" else np.asarray(out.prim, np.int32)
        row[f"{set_name}_hit_fraction"] = float(np.mean(ans if set_name == "shadow" else ans >= 0))
        row[f"{set_name}_digest"] = _digest(ans)
        if mr.check:
            agree[set_name] = mr.agreement(set_name, ans)
        sub = mr.count_idx[set_name]
        if row["kind"] == "brute":
            row[f"{set_name}_nodes_per_ray"] = row[f"{set_name}_node_tests_per_ray"] = 0.0
            row[f"{set_name}_tris_per_ray"] = float(len(mr.F))
            continue
        t0 = time.perf_counter()
        c = traversal_counts(acc, mr.V, mr.F, *(x[sub] for x in r), any_hit=set_name == "shadow")
        mine = ans[sub] if set_name == "shadow" else ans[sub] >= 0
        counts[set_name] = {
            "n": len(sub),
            **{f"{k}_per_ray": float(c[k].mean()) for k in COUNT_KEYS},
            # the replay reaches the same hit/miss verdicts as the timed device traversal
            "replay_agree": float(np.mean(np.isfinite(c["t"]) == mine)),
            "replay_s": time.perf_counter() - t0,
        }
        row[f"{set_name}_nodes_per_ray"] = counts[set_name]["inner_per_ray"]
        row[f"{set_name}_node_tests_per_ray"] = sum(
            counts[set_name][f"{k}_per_ray"] for k in ("box", "sphere", "plane")
        )
        row[f"{set_name}_tris_per_ray"] = counts[set_name]["tri_per_ray"]
    if counts:
        row["counts"] = counts
    if mr.check:
        row["oracle_exact"] = all(
            v.get("prim_agree", 1.0) == 1.0 and v.get("occluded_agree", 1.0) == 1.0
            for v in agree.values()
        )
    else:
        row["oracle_exact"] = None
        agree["skipped"] = f"more than oracle_max_triangles={rc['oracle_max_triangles']}"
    row["oracle"] = agree


def run_row(mesh, name, kind, options, cfg, mr: MeshRays):
    V, F = mesh["V"], mesh["F"]
    rc = cfg["rays"]
    row = {
        "mesh": mesh["name"],
        "structure": name,
        "kind": kind,
        "options": options,
        "n_triangles": len(F),
        "subdivisions": mesh["subdivisions"],
        "source": mesh["source"],
    }
    build_accel(V[:64], F[F.max(1) < 64][:32], kind=kind, **options)  # warm the numpy paths
    t0 = time.perf_counter()
    acc = build_accel(V, F, kind=kind, **options)
    row["build_s"] = time.perf_counter() - t0
    row["build_peak_rss_gib"] = peak_rss_gib()
    row["nbytes"] = int(acc.nbytes)
    row["bytes_per_triangle"] = acc.nbytes / max(len(F), 1)
    st = dict(acc.stats)
    for k in ("sah_cost", "bvh_sah_cost", "tightness_mean", "bvh_tightness_mean",
              "hierarchy_cost", "bvh_hierarchy_cost", "mode_counts", "n_nodes", "n_inner",
              "n_leaves", "max_depth", "references_per_triangle"):  # fmt: skip
        if k in st:
            row[k] = st[k]
    _traversal(row, acc, mr, rc)
    del acc
    # render: the Cornell box with the model inside, this structure over all its triangles
    scene = cornell_with(V, F, cfg["render"], kind)
    build = lambda v, f: build_accel(v, f, kind=kind, **options)  # rebased vertices
    arrays, _ = scene_arrays(scene, accel=build)
    res = render(scene, spp=int(cfg["render"]["spp"]), arrays=arrays, progress=False)
    row["render_s"] = res.stats["time_s"]
    row["render_compile_s"] = res.stats["compile_s"]
    row["render_samples_per_s"] = res.stats["samples_per_s"]
    row["render_nonfinite"] = res.stats["nonfinite_samples"]
    return row


def _row_base(mesh, name):
    """The fields every row of a (mesh, structure) cell starts with (peers and skipped cells too)."""
    return {
        "mesh": mesh["name"],
        "structure": name,
        "kind": "peer",
        "options": {},
        "n_triangles": mesh["n_triangles"],
        "subdivisions": mesh["subdivisions"],
        "source": mesh["source"],
    }


def run_mitsuba_row(mesh, cfg, mr: MeshRays):
    """Mitsuba 3 llvm_ad_rgb on the same rays (its own thread pool: all cores), and the same
    Cornell-box frame rendered through ``jaxray.interop.to_mitsuba``."""
    try:
        import _mitsuba_peer as peer

        mi, dr = peer.load()
    except (ImportError, SystemExit, RuntimeError, OSError) as e:
        return {**_row_base(mesh, "mitsuba"), "skipped": f"mitsuba unavailable: {e}"}
    from jaxray.interop import to_mitsuba

    V, F = mesh["V"], mesh["F"]
    scene, b1 = peer.build_scene(V, F)
    del scene
    scene, b2 = peer.build_scene(V, F)
    row = {**_row_base(mesh, "mitsuba"), "build_s": min(b1, b2), "threads": peer.thread_count()}
    reps = cfg["rays"]["reps"]
    agree = {}
    for set_name in RAY_SETS:
        r = mr.rays[set_name]
        if set_name == "shadow":
            t, ans = peer.time_occluded(scene, *r, reps=reps)
        else:
            t, _, ans = peer.time_intersect(scene, *r, reps=reps)
        row[f"{set_name}_mrays_s"] = len(r[0]) / t / 1e6
        if mr.check:
            agree[set_name] = mr.agreement(set_name, ans)
    row["oracle"] = agree
    del scene
    d, unsupported = to_mitsuba(cornell_with(V, F, cfg["render"], "bvh"))
    mscene = mi.load_dict(d)
    spp = int(cfg["render"]["spp"])
    mi.render(mscene, spp=spp, seed=1)  # warm-up: traces and compiles the kernel
    t0 = time.perf_counter()
    img = mi.render(mscene, spp=spp, seed=2)
    dr.eval(img)
    dr.sync_thread()
    row["render_s"] = time.perf_counter() - t0
    row["render_samples_per_s"] = (
        cfg["render"]["width"] * cfg["render"]["height"] * spp / row["render_s"]
    )
    row["render_export_unsupported"] = unsupported
    return row


def run_embree_row(mesh, cfg, mr: MeshRays):
    """Embree 4 (``embreex``) on the same rays: one thread, one ``rtcIntersect1`` /
    ``rtcOccluded1`` per ray; build = scene creation + commit (on the first query)."""
    try:
        import embreex  # noqa: F401
        from _peers import embree_intersect, embree_scene
    except ImportError as e:
        return {**_row_base(mesh, "embree"), "skipped": f"embreex unavailable: {e}"}
    V, F = mesh["V"], mesh["F"]
    one = mr.rays["coherent"]
    builds = []
    for _ in range(2):
        t0 = time.perf_counter()
        scene = embree_scene(V, F)
        embree_intersect(scene, one[0][:1], one[1][:1])  # commits the scene: builds its BVH
        builds.append(time.perf_counter() - t0)
    row = {**_row_base(mesh, "embree"), "build_s": min(builds), "threads": 1}
    agree = {}
    for set_name in RAY_SETS:
        r = mr.rays[set_name]
        best = math.inf
        for _ in range(max(1, cfg["rays"]["reps"])):
            t0 = time.perf_counter()
            if set_name == "shadow":
                ans = embree_intersect(scene, *r, occluded=True)
            else:
                ans = embree_intersect(scene, *r)[1]
            best = min(best, time.perf_counter() - t0)
        row[f"{set_name}_mrays_s"] = len(r[0]) / best / 1e6
        if mr.check:
            agree[set_name] = mr.agreement(set_name, ans)
    row["oracle"] = agree
    row["render_s"] = None
    return row


# ----------------------------------------------------------------------------------- adaptive
def run_adaptive(cfg, out: pathlib.Path) -> dict:
    ac = cfg["adaptive"]
    sc = builtin_scene("cornell-box")
    scene = sc.replace(
        camera=dataclasses.replace(sc.camera, width=int(ac["width"]), height=int(ac["height"])),
        integrator=dataclasses.replace(sc.integrator, max_depth=int(ac["max_depth"])),
    )
    ref_path = out / "cache" / f"adaptive-reference-{row_key('ref', ac)}.npy"
    if ref_path.is_file():
        ref = np.load(ref_path)
    else:
        ref = render(
            scene, spp=int(ac["reference_spp"]), spp_per_pass=64, seed=12345, progress=False
        ).image
        with atomic_path(ref_path) as tmp, open(tmp, "wb") as f:
            np.save(f, ref)
    spp_max, spp_pass = int(ac["spp_max"]), int(ac["spp_per_pass"])
    ad = render_adaptive(
        scene,
        threshold=float(ac["threshold"]),
        spp_max=spp_max,
        spp_per_pass=spp_pass,
        min_spp=int(ac["min_spp"]),
        max_tile=int(ac["max_tile"]),
        min_tile=int(ac["min_tile"]),
        seed=1,
    )
    curve = []
    uni = render(
        scene,
        spp=spp_max,
        spp_per_pass=spp_pass,
        seed=1,
        progress=False,
        callback=lambda i, img, s: curve.append((s["time_s"], s["spp"], relmse(img, ref))),
    )
    t_ad = ad.stats["time_s"]
    mean_spp = ad.stats["samples"] / (ad.spp.size)

    def at(xs, ys, x):  # linear interpolation, clamped to the measured range
        return float(np.interp(x, xs, ys))

    ts, spps, errs = (np.array(c) for c in zip(*curve, strict=True))
    return {
        "scene": "cornell-box (builtin)",
        "settings": ac,
        "samples_saved": ad.stats["samples_saved"],
        "samples": ad.stats["samples"],
        "samples_uniform": ad.stats["samples_uniform"],
        "mean_spp": mean_spp,
        "passes": ad.stats["passes"],
        "leaves": ad.stats["leaves"],
        "leaves_converged": ad.stats["leaves_converged"],
        "adaptive_time_s": t_ad,
        "adaptive_compile_s": ad.stats["compile_s"],
        "adaptive_relmse": relmse(ad.image, ref),
        "uniform_time_s_full": float(uni.stats["time_s"]),
        "uniform_relmse_full": relmse(uni.image, ref),
        "uniform_relmse_equal_time": at(ts, errs, t_ad),
        "uniform_relmse_equal_samples": at(spps, errs, mean_spp),
        "equal_time_error_ratio": relmse(ad.image, ref) / max(at(ts, errs, t_ad), 1e-30),
        "uniform_curve": [
            {"time_s": float(t), "spp": int(s), "relmse": float(e)} for t, s, e in curve
        ],
        "note": "relMSE (eps 1e-2) against a reference_spp uniform render with another seed; "
        "equal-time/equal-samples uniform errors interpolated on the uniform render's "
        "per-pass curve (clamped to its range). Render times exclude compilation.",
    }


# ----------------------------------------------------------------------------------- outputs
CSV_COLUMNS = ("mesh", "structure", "kind", "n_triangles", "subdivisions", "build_s", "nbytes",
               "bytes_per_triangle", "sah_cost", "bvh_sah_cost", "tightness_mean",
               "bvh_tightness_mean", "hierarchy_cost", "bvh_hierarchy_cost",
               *(f"{s}_{m}" for s in RAY_SETS for m in ("mrays_s", "nodes_per_ray",
                                                         "node_tests_per_ray", "tris_per_ray")),
               "render_s", "render_compile_s", "oracle_exact", "agrees_with_bvh", "threads",
               "build_peak_rss_gib", "peak_rss_gib", "mesh_note", "skipped")  # fmt: skip


def mark_agreement(rows):
    """``agrees_with_bvh`` per jaxray row: its face ids (closest hit) and occlusion flags equal the
    ``bvh`` row's on every ray of every set (digests), or None without a bvh row."""
    ref = {r["mesh"]: r for r in rows if r.get("structure") == "bvh" and "skipped" not in r}
    for r in rows:
        b = ref.get(r["mesh"])
        if r.get("kind") == "peer" or "skipped" in r or b is None:
            r["agrees_with_bvh"] = None
        else:
            r["agrees_with_bvh"] = all(r[f"{s}_digest"] == b[f"{s}_digest"] for s in RAY_SETS)
    return rows


def write_csv(path, rows):
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_COLUMNS, extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k) for k in CSV_COLUMNS})
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def _savefig(fig, path):
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120, bbox_inches="tight")


def plot(rows, out: pathlib.Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in rows if "skipped" not in r]
    meshes = list(dict.fromkeys(r["mesh"] for r in rows))
    structs = list(dict.fromkeys(r["structure"] for r in rows))
    get = {(r["mesh"], r["structure"]): r for r in rows}
    n_tri = {r["mesh"]: r["n_triangles"] for r in rows}
    for metric, fname, label in (
        ("build_s", "build_time.png", "build time [s]"),
        ("render_s", "render_time.png", "render time [s]"),
    ):
        fig, ax = plt.subplots(figsize=(max(6, 1.2 * len(meshes) * max(1, len(structs)) / 3), 4))
        wdt = 0.8 / max(len(structs), 1)
        any_bar = False
        for j, s in enumerate(structs):
            vals = [get.get((m, s), {}).get(metric) for m in meshes]
            xs = [i + j * wdt for i, v in enumerate(vals) if v]
            ax.bar(xs, [v for v in vals if v], wdt, label=s)
            any_bar |= bool(xs)
        ax.set_xticks([i + 0.4 - wdt / 2 for i in range(len(meshes))])
        ax.set_xticklabels([f"{m}\n{n_tri[m]:,}" for m in meshes], fontsize=8)
        if any_bar:  # (log axes need a positive value)
            ax.set_yscale("log")
        ax.set_ylabel(label)
        ax.legend(fontsize=7, ncol=2)
        _savefig(fig, out / fname)
        plt.close(fig)
    panels = (
        ("build_s", "build time [s]"),
        ("render_s", "render time [s]"),
        ("coherent_mrays_s", "coherent Mrays/s"),
        ("incoherent_mrays_s", "incoherent Mrays/s"),
        ("shadow_mrays_s", "shadow Mrays/s"),
        ("bytes_per_triangle", "bytes / triangle"),
    )
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    for ax, (metric, label) in zip(axes.ravel(), panels, strict=True):
        for s in structs:
            pts = sorted(
                (r["n_triangles"], r[metric]) for r in rows if r["structure"] == s and r.get(metric)
            )
            if pts:
                ax.plot(*zip(*pts, strict=True), "o-", label=s)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("triangles")
        ax.set_ylabel(label)
    axes[0, 0].legend(fontsize=7)
    _savefig(fig, out / "vs_triangles.png")
    plt.close(fig)
    # node and triangle tests per ray (host replay), grouped bars per mesh, one panel per ray set
    counted = [s for s in structs if any("counts" in get.get((m, s), {}) for m in meshes)]
    if counted:
        fig, axes = plt.subplots(2, 3, figsize=(15, 7), sharex=True)
        wdt = 0.8 / len(counted)
        for col, set_name in enumerate(RAY_SETS):
            for ax, metric, label in (
                (axes[0, col], "nodes_per_ray", "inner nodes visited / ray"),
                (axes[1, col], "tris_per_ray", "triangle tests / ray"),
            ):
                any_bar = False
                for j, s in enumerate(counted):
                    vals = [get.get((m, s), {}).get(f"{set_name}_{metric}") for m in meshes]
                    xs = [i + j * wdt for i, v in enumerate(vals) if v]
                    ax.bar(xs, [v for v in vals if v], wdt, label=s)
                    any_bar |= bool(xs)
                if any_bar:
                    ax.set_yscale("log")
                if col == 0:
                    ax.set_ylabel(label)
                ax.set_title(set_name, fontsize=9)
                ax.set_xticks([i + 0.4 - wdt / 2 for i in range(len(meshes))])
                ax.set_xticklabels([f"{m}\n{n_tri[m]:,}" for m in meshes], fontsize=7)
        axes[0, 0].legend(fontsize=7, ncol=2)
        fig.tight_layout()
        _savefig(fig, out / "tests_per_ray.png")
        plt.close(fig)


# ----------------------------------------------------------------------------------- main
def structures_of(cfg):
    """(name, kind, options) of every cell of a mesh: the configured kinds, then the variants."""
    out = [(k, k, cfg["accel_options"].get(k, {})) for k in cfg["accels"]]
    return out + [(v["name"], v["kind"], v.get("options") or {}) for v in cfg["variants"]]


def run_cell(mesh, name, kind, options, cfg, mr: MeshRays) -> dict:
    """One (mesh, structure) cell; beyond the kind's ``max_triangles``, or out of memory, a row
    with the reason it was skipped."""
    n = mesh["n_triangles"]
    limit = cfg["max_triangles"].get(kind)
    if limit is not None and n > limit:
        return {**_row_base(mesh, name), "kind": kind, "options": options,
                "skipped": f"{kind} not run beyond max_triangles={limit:,} (memory / time "
                f"budget of the config), this mesh has {n:,}"}  # fmt: skip
    try:
        if kind == "peer":
            return (run_mitsuba_row if name == "mitsuba" else run_embree_row)(mesh, cfg, mr)
        return run_row(mesh, name, kind, options, cfg, mr)
    except MemoryError as e:
        gc.collect()
        return {**_row_base(mesh, name), "kind": kind, "options": options,
                "skipped": f"out of memory: {type(e).__name__}: {e}"}  # fmt: skip


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="results/structures", help="output folder")
    ap.add_argument("--config", default=str(DEFAULT_CONFIG))
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="the config's `quick:` overrides")
    mode.add_argument("--full", action="store_true", help="the config's `full:` overrides")
    ap.add_argument("--skip-adaptive", action="store_true")
    args = ap.parse_args(argv)
    cfg_path = pathlib.Path(args.config)
    run_mode = "quick" if args.quick else "full" if args.full else None
    cfg = load_config(cfg_path, run_mode)
    out = pathlib.Path(args.out)
    (out / "rows").mkdir(parents=True, exist_ok=True)
    meshes, notes = load_meshes(cfg)
    structures = structures_of(cfg)
    structures += [(p, "peer", {}) for p in cfg["peers"]]
    rows = []
    rc = cfg["rays"]
    for mesh in meshes:
        F = mesh["F"]
        mesh_id = {
            "name": mesh["name"],
            "source": mesh["source"],
            "sub": mesh["subdivisions"],
            "n": len(F),
            "digest": hashlib.sha256(F[: 1 << 16].tobytes()).hexdigest(),
        }
        mr = None  # rays and oracle answers, made when the first unfinished cell needs them
        for name, kind, options in structures:
            limit = cfg["max_triangles"].get(kind)
            key = row_key(mesh_id, name, kind, options, rc, cfg["render"], limit)
            path = out / "rows" / f"{key}.json"
            if path.is_file():
                rows.append(json.loads(path.read_text()))
                print(f"[done] {mesh['name']:>16s} {name:>16s}", flush=True)
                continue
            attempt = path.with_suffix(".attempt")
            if attempt.is_file():  # an earlier run died in this cell (e.g. killed for memory)
                row = {**_row_base(mesh, name), "kind": kind, "options": options,
                       "skipped": f"an earlier run started this cell and died before finishing "
                       f"(killed for memory?); delete {path} to retry"}  # fmt: skip
            else:
                write_json(attempt, {"started": time.time(), "pid": os.getpid()})
                if mr is None:
                    mr = MeshRays(mesh, rc)
                row = run_cell(mesh, name, kind, options, cfg, mr)
            if "note" in mesh:
                row["mesh_note"] = mesh["note"]
            row["key"] = key
            row["load_avg"] = list(os.getloadavg())
            row["peak_rss_gib"] = peak_rss_gib()
            write_json(path, row)
            attempt.unlink(missing_ok=True)
            rows.append(row)
            print(
                f"[row ] {mesh['name']:>16s} {name:>16s} "
                + (
                    f"skipped: {row['skipped']}"
                    if "skipped" in row
                    else " ".join(
                        f"{k}={row[k]:.4g}"
                        for k in (
                            "build_s",
                            "coherent_mrays_s",
                            "incoherent_mrays_s",
                            "shadow_mrays_s",
                            "coherent_tris_per_ray",
                            "render_s",
                        )
                        if isinstance(row.get(k), float)
                    )
                ),
                flush=True,
            )
        del mr
        del mesh["V"], mesh["F"]  # the next (bigger) mesh's cells run without this one
    mark_agreement(rows)
    machine = {
        **cpu_info(),
        "jax": jax.__version__,
        "jax_devices": [str(d) for d in jax.devices()],
        "platform": platform.platform(),
        "load_avg_at_end": list(os.getloadavg()),
        "peak_rss_gib": peak_rss_gib(),
    }
    result = {
        "config": str(cfg_path),
        "mode": run_mode or "default",
        "notes": notes,
        "machine": machine,
        "settings": {
            "rays": rc,
            "render": cfg["render"],
            "max_triangles": cfg["max_triangles"],
            "counts_note": f"node/triangle tests per ray: host replay "
            "(jaxray.accel.counting.traversal_counts) on a random subsample of "
            f"{rc['counts']} rays of each set",
            "peers_note": "mitsuba: llvm_ad_rgb ray_intersect/ray_test on its thread pool "
            "(threads column), Cornell-box frame via jaxray.interop.to_mitsuba; embree: embreex, "
            "one thread, one rtcIntersect1/rtcOccluded1 per ray; jaxray: all host devices",
        },
        "meshes": [{k: v for k, v in m.items() if k not in ("V", "F")} for m in meshes],
        "rows": rows,
    }
    if not args.skip_adaptive:
        key = row_key("adaptive", cfg["adaptive"])
        path = out / "rows" / f"adaptive-{key}.json"
        if path.is_file():
            adaptive = json.loads(path.read_text())
        else:
            adaptive = run_adaptive(cfg, out)
            write_json(path, adaptive)
        write_json(out / "adaptive.json", adaptive)
        result["adaptive"] = {k: v for k, v in adaptive.items() if k != "uniform_curve"}
        print(
            "[adaptive] samples saved {:.1%}, relMSE adaptive {:.3g} vs uniform at equal time "
            "{:.3g}".format(
                adaptive["samples_saved"],
                adaptive["adaptive_relmse"],
                adaptive["uniform_relmse_equal_time"],
            ),
            flush=True,
        )
    write_json(out / "structures.json", result)
    write_csv(out / "structures.csv", rows)
    plot(rows, out)
    print(
        f"wrote {out}/structures.json, structures.csv, build_time.png, render_time.png, "
        "tests_per_ray.png, vs_triangles.png"
        + (", adaptive.json" if not args.skip_adaptive else "")
    )
    return result


if __name__ == "__main__":
    try:
        main()
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
