"""The structures study (experiments/structures.py) end to end on a tiny mesh written to a
temporary data folder: the CSV's columns, node and triangle tests per ray, agreement between the
structures and with the oracle, skipped cells with their reason, resumability, and config errors.
"""

import csv
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))

import structures as study

from jaxray._errors import ConfigError

RAYS = {"coherent_width": 12, "incoherent": 144, "oracle": 64, "oracle_max_triangles": 10**6,
        "counts": 48, "reps": 1, "seed": 0}  # fmt: skip
RENDER = {"width": 8, "height": 8, "spp": 1, "spp_per_pass": 1, "max_depth": 2,
          "model_height_mm": 230}  # fmt: skip
ADAPTIVE = {"width": 8, "height": 8, "threshold": 0.01, "spp_max": 8, "spp_per_pass": 4,
            "min_spp": 4, "max_tile": 4, "min_tile": 2, "reference_spp": 16, "max_depth": 2}  # fmt: skip


def _write_data(root: Path):
    m = trimesh.creation.icosphere(subdivisions=2)
    bump = 1 + 0.1 * np.random.default_rng(0).standard_normal((len(m.vertices), 1))
    m = trimesh.Trimesh(np.asarray(m.vertices) * bump, m.faces, process=False)
    (root / "stanford").mkdir(parents=True)
    m.export(root / "stanford" / "tiny.ply")
    return len(m.faces)


def _config(path: Path, accels, peers, max_triangles=None, **extra):
    cfg = {
        "meshes": [{"name": "tiny", "file": "stanford/tiny.ply"}],
        "subdivided": [],
        "accels": accels,
        "accel_options": {},
        "variants": [],
        "max_triangles": max_triangles or {"brute": 100},
        "rays": RAYS,
        "render": RENDER,
        "adaptive": ADAPTIVE,
        "peers": peers,
        **extra,
    }
    path.write_text(yaml.safe_dump(cfg))
    return path


def _run(tmp: Path, accels, peers, max_triangles=None):
    n = _write_data(tmp / "data")
    cfg = _config(tmp / "structures.yaml", accels, peers, max_triangles)
    out = tmp / "out"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JAXRAY_DATA", str(tmp / "data"))
        result = study.main(["--config", str(cfg), "--out", str(out), "--skip-adaptive"])
        mtimes = {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()}
        again = study.main(["--config", str(cfg), "--out", str(out), "--skip-adaptive"])
    return n, out, result, mtimes, again


def _check_rows(n, out, result, mtimes, again, kinds, brute_runs=False):
    with open(out / "structures.csv", newline="") as f:
        reader = csv.DictReader(f)
        assert tuple(reader.fieldnames) == study.CSV_COLUMNS
        csv_rows = list(reader)
    rows = {r["structure"]: r for r in result["rows"]}
    assert [r["structure"] for r in csv_rows] == [r["structure"] for r in result["rows"]]
    if brute_runs:  # the oracle itself, as a structure: same hits, every triangle tested
        kinds = [*kinds, "brute"]
        assert rows["brute"]["coherent_tris_per_ray"] == n
    else:  # brute force is beyond its max_triangles: a row saying why, no numbers
        assert "max_triangles=100" in rows["brute"]["skipped"]
        assert f"{n:,}" in rows["brute"]["skipped"]
        assert "build_s" not in rows["brute"]
    for k in kinds:
        r = rows[k]
        assert "skipped" not in r, r.get("skipped")
        assert r["n_triangles"] == n and r["bytes_per_triangle"] > 0 and r["build_s"] > 0
        assert r["oracle_exact"] is True  # closest hits and any-hit equal the oracle's
        assert r["agrees_with_bvh"] is True  # same face ids / occlusion on every ray
        for s in study.RAY_SETS:
            if k == "brute":
                continue
            c = r["counts"][s]
            assert c["n"] == RAYS["counts"] and c["replay_agree"] == 1.0
            # rays hit the mesh: nodes are visited and triangles tested
            assert r[f"{s}_nodes_per_ray"] > 0 and r[f"{s}_tris_per_ray"] > 0
            assert r[f"{s}_node_tests_per_ray"] >= r[f"{s}_nodes_per_ray"]
            assert r[f"{s}_tris_per_ray"] < 0.5 * n  # far fewer than brute force
            assert r[f"{s}_mrays_s"] > 0
        assert r["render_s"] > 0 and r["render_nonfinite"] == 0
    for cr in csv_rows:
        if cr["structure"] in kinds:
            assert float(cr["coherent_tris_per_ray"]) > 0 and cr["agrees_with_bvh"] == "True"
    # rerun: every cell is read back, nothing recomputed or rewritten
    assert {p.name: p.stat().st_mtime_ns for p in (out / "rows").iterdir()} == mtimes
    for a, b in zip(again["rows"], result["rows"], strict=True):
        assert a["key"] == b["key"] and a.get("build_s") == b.get("build_s")
    for fig in ("build_time.png", "render_time.png", "tests_per_ray.png", "vs_triangles.png"):
        assert (out / fig).stat().st_size > 0
    return rows


def test_study_bvh_with_embree(tmp_path):
    """The study's whole code path for one structure and a peer (the every-structure run below
    is marked slow: each structure compiles three traversals and a path tracer)."""
    pytest.importorskip("embreex", reason="embreex is not installed (pip install -e '.[peers]')")
    n, out, result, mtimes, again = _run(tmp_path, ["bvh", "brute"], ["embree"])
    rows = _check_rows(n, out, result, mtimes, again, ["bvh"])
    e = rows["embree"]
    assert e["threads"] == 1 and e["build_s"] > 0
    for s in study.RAY_SETS:
        assert e[f"{s}_mrays_s"] > 0
    assert e["oracle"]["coherent"]["hit_miss_agree"] > 0.97
    assert e["oracle"]["shadow"]["occluded_agree"] > 0.97
    c = rows["bvh"]["counts"]["incoherent"]  # a binary BVH tests two boxes per node visit
    assert c["box_per_ray"] == 2 * c["inner_per_ray"] and c["plane_per_ray"] == 0
    # a run that died inside a cell (its attempt marker left behind) is not retried blindly
    key = rows["bvh"]["key"]
    (out / "rows" / f"{key}.json").unlink()
    (out / "rows" / f"{key}.attempt").write_text("{}")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("JAXRAY_DATA", str(tmp_path / "data"))
        third = study.main(["--config", str(tmp_path / "structures.yaml"), "--out", str(out),
                            "--skip-adaptive"])  # fmt: skip
    b = next(r for r in third["rows"] if r["structure"] == "bvh")
    assert "died before finishing" in b["skipped"] and key in b["skipped"]
    assert not (out / "rows" / f"{key}.attempt").exists()


@pytest.mark.slow
def test_study_every_structure_agrees(tmp_path):
    kinds = ["bvh", "bvh4", "bvh8", "hbvh", "kdtree", "octree", "bsp"]
    n, out, result, mtimes, again = _run(tmp_path, [*kinds, "brute"], [], {"brute": 4096})
    rows = _check_rows(n, out, result, mtimes, again, kinds, brute_runs=True)
    # each structure reports the tests it performs
    inc = {k: rows[k]["counts"]["incoherent"] for k in kinds}
    assert inc["kdtree"]["plane_per_ray"] > 0 and inc["bsp"]["plane_per_ray"] > 0
    assert inc["octree"]["box_per_ray"] == 8 * inc["octree"]["inner_per_ray"]
    assert inc["bvh8"]["inner_per_ray"] < inc["bvh4"]["inner_per_ray"] < inc["bvh"]["inner_per_ray"]


def test_subdivided_meshes_say_so(tmp_path, monkeypatch):
    _write_data(tmp_path / "data")
    monkeypatch.setenv("JAXRAY_DATA", str(tmp_path / "data"))
    cfg = study.load_config(
        _config(
            tmp_path / "c.yaml",
            ["bvh"],
            [],
            subdivided=[{"base": "tiny", "target_triangles": 1000}],
        )
    )
    meshes, notes = study.load_meshes(cfg)
    assert notes == []
    sub = meshes[1]
    assert sub["name"] == "tiny-sub1" and sub["n_triangles"] == 4 * meshes[0]["n_triangles"]
    assert "subdivided from stanford/tiny.ply" in sub["note"] and "real mesh" in sub["note"]


def test_modes_and_config_errors(tmp_path):
    path = _config(
        tmp_path / "c.yaml", "all", [], quick={"rays": {**RAYS, "counts": 7}}, full={"peers": []}
    )
    assert study.load_config(path)["rays"]["counts"] == RAYS["counts"]
    assert study.load_config(path, "quick")["rays"]["counts"] == 7
    assert "auto" not in study.load_config(path)["accels"]
    bad = _config(tmp_path / "bad.yaml", ["bvh"], [], max_triangles={"bvh": -1})
    with pytest.raises(ConfigError, match="bad.yaml: max_triangles: expected a mapping"):
        study.load_config(bad)
    bad = _config(tmp_path / "bad2.yaml", ["bvh"], ["povray"])
    with pytest.raises(ConfigError, match="peers"):
        study.load_config(bad)
    bad = _config(tmp_path / "bad3.yaml", ["bvh"], [], quick={"colour": 1})
    with pytest.raises(ConfigError, match="quick: expected top-level keys only"):
        study.load_config(bad)
