"""The experiment runner (``jaxray experiment``): configs and their errors, run keys, a real sweep
killed with SIGKILL and resumed, skipping of finished runs, the run table and figures."""

import csv
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from jaxray import metrics
from jaxray._errors import ConfigError, JaxrayError
from jaxray.cli import main
from jaxray.config import load_experiment
from jaxray.data import has_data
from jaxray.experiment import (
    load_base_scene,
    log_passes,
    mitsuba_available,
    plan,
    read_progress,
    read_table,
    run_experiment,
)
from jaxray.io import read_image

ROOT = Path(__file__).resolve().parents[1]
SMOKE = ROOT / "configs" / "experiments" / "smoke.yaml"
CONFIGS = sorted((ROOT / "configs" / "experiments").glob("*.yaml"))
#: smoke.yaml: path tracer over {bvh, brute} x {4, 8} spp, plus Mitsuba over {4, 8} spp.
N_JAXRAY_RUNS = 4
N_RUNS = N_JAXRAY_RUNS + (2 if mitsuba_available() else 0)


def _write(tmp_path, text: str, name: str = "exp.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


BASE = """\
name: t
scene: cornell-box
film: {width: 8, height: 8}
reference: {integrator: path, spp: 4}
"""


# ------------------------------------------------------------------------ configs and their errors
@pytest.mark.parametrize(
    "body, line, needles",
    [
        (BASE + "methods:\n  - {name: a}\nsweeep: {spp: [1]}\n", 7, ["sweeep", "did you mean 'sweep'"]),
        (BASE + "methods: []\n", 5, ["methods", "non-empty list"]),
        (BASE + "methods:\n  - {name: a, integrator: pathh}\n", 6, ["methods[0]", "pathh", "path"]),
        (BASE + "methods:\n  - {name: a, accel: bhv}\n", 6, ["methods[0].accel", "bhv", "bvh"]),
        (BASE + "methods:\n  - {name: a}\n  - {name: a}\n", 7, ["methods[1]", "used twice"]),
        (BASE + "methods:\n  - name: a\n    params: {radius: 2.0}\n", 6,
         ["methods[0]", "no parameter 'radius'"]),
        (BASE + "methods:\n  - name: a\n    sweep:\n      colour: [1, 2]\n", 8,
         ["methods[0].sweep.colour", "cannot sweep"]),
        (BASE + "methods:\n  - name: a\n    sweep:\n      params.radius: [1, 2]\n", 6,
         ["methods[0]", "radius"]),
        (BASE + "methods:\n  - name: a\n    sweep:\n      spp: []\n", 8, ["sweep.spp", "non-empty"]),
        (BASE + "methods:\n  - {name: a, spp: 0}\n", 6, ["methods[0].spp", ">= 1"]),
        (BASE + "methods:\n  - {name: a}\nsweep:\n  params.photons: [1, 2]\n", 8,
         ["sweep.params.photons", "no method"]),
        (BASE.replace("reference: {integrator: path, spp: 4}", "reference: {image: nope.exr}")
         + "methods:\n  - {name: a}\n", 4, ["reference.image", "nope.exr", "does not exist"]),
        (BASE.replace("scene: cornell-box", "scene: missing.xml") + "methods:\n  - {name: a}\n", 2,
         ["scene", "missing.xml", "does not exist"]),
        (BASE + "methods:\n  - {name: a, renderer: mitsuba, accel: bvh}\n", 6,
         ["methods[0].accel", "mitsuba"]),
        (BASE + "methods:\n  - {name: a, exclude: [path]}\n", 6,
         ["methods[0].exclude", "integrator: '*'"]),
        (BASE + "methods:\n  - {name: a\n", 7, ["malformed YAML"]),
    ],
)  # fmt: skip
def test_bad_config_exits_2_naming_file_line_and_field(tmp_path, capsys, body, line, needles):
    cfg = _write(tmp_path, body)
    out = tmp_path / "out"
    assert main(["experiment", str(cfg), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"{cfg}:{line}" in err, err
    for n in needles:
        assert n in err, (n, err)
    assert not out.exists()


def test_missing_config_file_and_other_experiment_in_out(tmp_path, capsys):
    assert main(["experiment", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    out = tmp_path / "o"
    out.mkdir()
    (out / "experiment.json").write_text(json.dumps({"name": "other"}))
    cfg = _write(tmp_path, BASE + "methods:\n  - {name: a}\n")
    assert main(["experiment", str(cfg), "--out", str(out), "--no-progress"]) == 2
    assert "holds experiment 'other'" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["experiment.json"]
    # a directory with a table of unknown origin is not written into either
    other = tmp_path / "other"
    other.mkdir()
    (other / "runs.csv").write_text("mine\n")
    assert main(["experiment", str(cfg), "--out", str(other), "--no-progress"]) == 2
    assert "holds runs.csv but no experiment.json" in capsys.readouterr().err
    assert (other / "runs.csv").read_text() == "mine\n" and len(list(other.iterdir())) == 1


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_checked_in_configs_plan(path):
    """Every checked-in runner experiment parses and every run it names is a valid combination
    (configs of the study scripts in experiments/, without ``methods:``, are not runner configs)."""
    import yaml

    if "methods" not in yaml.safe_load(path.read_text()):
        pytest.skip(f"{path.name} is a study script's config, not a runner experiment")
    if "data:" in path.read_text() and not has_data():
        pytest.skip("needs the data folder (JAXRAY_DATA)")
    cfg = load_experiment(path)
    try:
        base = load_base_scene(cfg)
    except JaxrayError as e:  # the scene it names reads meshes from the data folder
        if has_data() or "no data folder" not in str(e):
            raise
        pytest.skip(f"its scene needs the data folder (JAXRAY_DATA): {e}")
    runs, _ = plan(cfg, base, "ref")
    assert runs and len({r.key for r in runs}) == len(runs)


def test_run_keys_follow_the_resolved_config(tmp_path):
    text = BASE + "methods:\n  - {name: a, max_depth: 3}\nsweep:\n  spp: [2, 4]\n  seed: [0, 1]\n"
    cfg = load_experiment(_write(tmp_path, text))
    scene = load_base_scene(cfg)
    runs, _ = plan(cfg, scene, "ref")
    assert [r.sweep for r in runs] == [
        {"spp": 2, "seed": 0}, {"spp": 2, "seed": 1}, {"spp": 4, "seed": 0}, {"spp": 4, "seed": 1}
    ]  # fmt: skip
    assert len({r.key for r in runs}) == 4
    assert all(r.config["max_depth"] == 3 and r.config["width"] == 8 for r in runs)
    # Same config -> same keys; a changed field or reference -> other keys.
    assert [r.key for r in plan(cfg, scene, "ref")[0]] == [r.key for r in runs]
    assert not {r.key for r in plan(cfg, scene, "other-ref")[0]} & {r.key for r in runs}
    cfg4 = load_experiment(_write(tmp_path, text.replace("max_depth: 3", "max_depth: 4"), "b.yaml"))
    assert not {r.key for r in plan(cfg4, load_base_scene(cfg4), "ref")[0]} & {r.key for r in runs}


def test_every_registered_integrator_expands(tmp_path):
    from jaxray.integrators.registry import INTEGRATORS

    cfg = load_experiment(_write(tmp_path, BASE + "methods:\n  - {name: all, integrator: '*'}\n"))
    runs, skipped = plan(cfg, load_base_scene(cfg), "ref")
    names = {r.config["integrator"] for r in runs} | {s["integrator"] for s in skipped}
    assert names == set(INTEGRATORS)


def test_mitsuba_method_is_skipped_when_not_importable(tmp_path, monkeypatch):
    import jaxray.experiment as ex

    monkeypatch.setattr(ex, "mitsuba_available", lambda variant=None: False)
    text = BASE + "methods:\n  - {name: a}\n  - {name: mi, renderer: mitsuba}\n"
    cfg = load_experiment(_write(tmp_path, text))
    runs, skipped = ex.plan(cfg, load_base_scene(cfg), "ref")
    assert [r.method for r in runs] == ["a"]
    assert skipped == [{"method": "mi", "reason": "mitsuba is not importable"}]


@pytest.mark.skipif(not mitsuba_available("scalar_rgb"), reason="needs the mitsuba package")
def test_mitsuba_llvm_without_llvm_17_is_skipped_not_crashed(tmp_path, monkeypatch):
    """Dr.Jit aborts the whole process on LLVM 14-16: without an LLVM 17+ library the LLVM
    variants are reported missing (the experiment skips them, import_mitsuba raises a clear
    error) instead of being loaded; the scalar variants need no LLVM."""
    import glob

    import jaxray.experiment as ex

    monkeypatch.delenv("DRJIT_LIBLLVM_PATH", raising=False)
    monkeypatch.setattr(glob, "glob", lambda pattern: [])
    assert ex.llvm_library() is None
    assert "LLVM 17 or newer" in ex.mitsuba_missing("llvm_ad_rgb")
    assert ex.mitsuba_missing("scalar_rgb") is None
    with pytest.raises(ConfigError, match="libllvm19"):
        ex.import_mitsuba("llvm_ad_rgb")
    text = BASE + "methods:\n  - {name: a}\n  - {name: mi, renderer: mitsuba}\n"
    cfg = load_experiment(_write(tmp_path, text))
    runs, skipped = ex.plan(cfg, load_base_scene(cfg), "ref")
    assert [r.method for r in runs] == ["a"]
    assert [s["method"] for s in skipped] == ["mi"] and "LLVM 17" in skipped[0]["reason"]
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", "/some/libLLVM.so")
    assert ex.mitsuba_missing("llvm_ad_rgb") is None


@pytest.mark.parametrize("shape", [(7, 9, 3), (16, 16, 3), (61, 40, 3)])
def test_ssim_equals_scikit_image(shape):
    from skimage.metrics import structural_similarity

    rng = np.random.default_rng(shape[0])
    ref = rng.gamma(0.5, 4.0, shape)
    img = np.abs(ref + rng.normal(0.0, 0.5, shape))
    for rng_ in (None, 3.0):
        want = structural_similarity(img, ref, channel_axis=-1,
                                     data_range=float(ref.max() - ref.min()) if rng_ is None
                                     else rng_)  # fmt: skip
        assert metrics.ssim(img, ref, data_range=rng_) == pytest.approx(want, abs=1e-12)
    assert metrics.ssim(ref, ref) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="7x7"):
        metrics.ssim(ref[:6], ref[:6])


def test_log_passes_are_log_spaced_and_end_at_the_last_pass():
    assert log_passes(1, 8) == [0]
    k = log_passes(1000, 10)
    assert k[0] == 0 and k[-1] == 999 and len(k) == 10
    # pass counts (k + 1) are the log-spaced points 1 ... 1000, rounded
    assert np.all(np.abs(np.asarray(k) + 1 - np.geomspace(1, 1000, 10)) <= 0.5)
    assert log_passes(3, 24) == [0, 1, 2]


# --------------------------------------------------------------------- a real sweep, killed, resumed
def _files_are_whole(out: Path) -> None:
    """Every visible file under ``out`` parses (no truncated JSON/CSV/EXR/PNG/NPZ)."""
    for p in out.rglob("*"):
        if not p.is_file() or p.name.startswith("."):
            continue
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".csv":
            with open(p, newline="") as f:
                rows = list(csv.reader(f))
            assert rows and all(len(r) == len(rows[0]) for r in rows), p
        elif p.suffix in (".exr", ".png"):
            assert np.isfinite(read_image(p)).all(), p
        elif p.suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                for k in z.files:
                    np.asarray(z[k])  # reads (and CRC-checks) every member


@pytest.fixture(scope="module")
def killed_and_resumed(tmp_path_factory):
    """Start the smoke sweep in a subprocess, SIGKILL it while its second run renders, check the
    wreck, then resume it in this process and run it once more."""
    out = tmp_path_factory.mktemp("smoke") / "out"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxray.cli", "experiment", str(SMOKE), "--out", str(out),
         "--no-progress"],
        env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.time() + 600
    try:
        while time.time() < deadline:
            runs = list((out / "runs").glob("*")) if (out / "runs").is_dir() else []
            done = [r for r in runs if (r / "result.json").is_file()]
            started = [r for r in runs if (r / "config.json").is_file()]
            if done and len(started) > len(done):
                break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        else:
            pytest.fail("the sweep made no progress")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        proc.stderr.close()
    wreck = {
        "done": sorted(r.name for r in (out / "runs").iterdir() if (r / "result.json").is_file()),
        "all": sorted(r.name for r in (out / "runs").iterdir()),
    }
    _files_are_whole(out)
    cfg = load_experiment(SMOKE)
    resumed = run_experiment(cfg, out, log=lambda s: None)
    again = run_experiment(cfg, out, log=lambda s: None)
    return cfg, out, wreck, resumed, again


def test_killed_sweep_resumes_only_the_missing_runs(killed_and_resumed):
    _, out, wreck, resumed, again = killed_and_resumed
    assert wreck["done"] and len(wreck["all"]) > len(wreck["done"])  # killed mid-run
    assert sorted(resumed.skipped_runs) == wreck["done"]
    assert len(resumed.rendered) == N_RUNS - len(wreck["done"]) and not resumed.failed
    assert set(resumed.rendered).isdisjoint(wreck["done"])
    # A second invocation renders nothing and leaves the table as it was.
    assert again.rendered == [] and len(again.skipped_runs) == N_RUNS
    assert [r["key"] for r in again.rows] == [r["key"] for r in resumed.rows]
    _files_are_whole(out)
    assert [p.name for p in out.rglob(".*") if p.is_file()] == [".lock"]  # no temporary files


def test_a_second_process_on_the_same_out_is_refused(killed_and_resumed, capsys):
    import fcntl

    _, out, _, _, _ = killed_and_resumed
    with open(out / ".lock", "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as a running experiment holds it
        assert main(["experiment", str(SMOKE), "--out", str(out), "--no-progress"]) == 2
        fcntl.flock(f, fcntl.LOCK_UN)
    assert "another jaxray experiment is running" in capsys.readouterr().err


def test_run_table_and_outputs(killed_and_resumed):
    _, out, _, _, _ = killed_and_resumed
    rows = read_table(out)
    with open(out / "runs.csv", newline="") as f:
        csv_rows = list(csv.DictReader(f))
    assert len(rows) == len(csv_rows) == N_RUNS
    assert [r["key"] for r in csv_rows] == [r["key"] for r in rows]
    ref_dir = next((out / "reference").iterdir())
    reference = read_image(ref_dir / "image.exr")
    assert reference.shape == (16, 16, 3) and reference.mean() > 0
    for row in rows:
        run = out / "runs" / row["key"]
        assert json.loads((run / "config.json").read_text())["config"]["spp"] == row["spp"]
        img = read_image(run / "image.exr")
        assert img.shape == (16, 16, 3) and np.isfinite(img).all()
        # The table's metrics are the written image's, and efficiency is 1 / (MSE * time).
        assert row["mse"] == pytest.approx(metrics.mse(img, reference), rel=1e-5)
        assert row["psnr"] == pytest.approx(metrics.psnr(img, reference), rel=1e-5)
        assert row["efficiency"] == pytest.approx(1.0 / (row["mse"] * row["time_s"]))
        prog = read_progress(run)
        assert prog[-1]["spp"] == row["spp"] and prog[-1]["mse"] == pytest.approx(row["mse"])
        assert [p["spp"] for p in prog] == sorted({p["spp"] for p in prog})
        assert all(np.diff([p["time_s"] for p in prog]) > 0)
        assert row["time_s"] > 0 and row["overhead_s"] >= 0
        # The overhead (wall - render - compile - structure build) and its parts.
        t = json.loads((run / "result.json").read_text())["timings"]
        parts = [t[k] for k in ("setup_s", "log_s", "checkpoint_s", "write_s", "other_s")]
        assert min(parts) >= 0 and sum(parts) == pytest.approx(t["overhead_s"], abs=1e-3)
        assert t["wall_s"] == pytest.approx(t["time_s"] + t["compile_s"] + t["accel_build_s"]
                                            + t["overhead_s"], abs=1e-3)  # fmt: skip
        assert row["overhead_frac"] == pytest.approx(row["overhead_s"] / row["time_s"])
    # More samples -> lower error (8 vs 4 spp, same method and structure, nested sample sets).
    by = {(r["method"], r.get("accel"), r["spp"]): r for r in rows}
    for (method, accel, spp), r in by.items():
        if spp == 4:
            assert by[(method, accel, 8)]["mse"] < r["mse"]
    # The structure does not change the image: same seed, same samples.
    for spp in (4, 8):
        a, b = (read_image(out / "runs" / by[("path", k, spp)]["key"] / "image.exr")
                for k in ("bvh", "brute"))  # fmt: skip
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)
    assert {"setup_s", "log_s", "write_s", "overhead_s", "overhead_frac"} <= set(csv_rows[0])
    with open(out / "progress.csv", newline="") as f:
        assert {r["key"] for r in csv.DictReader(f)} == {r["key"] for r in rows}
    for fig in ("error_vs_time.png", "equal_time.png"):
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_dry_run_lists_runs_as_done(killed_and_resumed, capsys):
    _, out, _, _, _ = killed_and_resumed
    assert main(["experiment", str(SMOKE), "--out", str(out), "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    lines = [line for line in lines if not line.startswith("skipping ")]  # e.g. mitsuba absent
    assert len(lines) == N_RUNS and all(" done " in line for line in lines)


# ------------------------------------------------------------------------------------ notebooks
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _code_cells(path: Path) -> list[str]:
    nb = json.loads(path.read_text())
    return ["".join(c["source"]) for c in nb["cells"] if c["cell_type"] == "code"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_is_valid_nbformat_4_and_compiles(path):
    import ast

    nb = json.loads(path.read_text())
    assert nb["nbformat"] == 4 and isinstance(nb["nbformat_minor"], int)
    assert nb["metadata"]["kernelspec"]["language"] == "python"
    assert nb["cells"]
    for cell in nb["cells"]:
        assert cell["cell_type"] in ("markdown", "code") and isinstance(cell["metadata"], dict)
        assert isinstance(cell["source"], list) and all(isinstance(s, str) for s in cell["source"])
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None  # stored clean
    code = _code_cells(path)
    assert code
    for src in code:
        tree = ast.parse(src)
        # notebooks use the library; they define none of their own
        assert not [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.ClassDef))]
        roots = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
                 for a in n.names}  # fmt: skip
        roots |= {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert roots <= {"jaxray", "numpy", "matplotlib", "os", "pathlib", "dataclasses"}, roots


def test_run_table_notebook_executes(killed_and_resumed, monkeypatch):
    """The run-table notebook, top to bottom, on the finished smoke sweep (it renders nothing)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    _, out, _, _, _ = killed_and_resumed
    monkeypatch.setenv("JAXRAY_NOTEBOOK_OUT", str(out))
    namespace: dict = {}
    for src in _code_cells(ROOT / "notebooks" / "02_experiment_table.ipynb"):
        exec(compile(src, "02_experiment_table.ipynb", "exec"), namespace)  # noqa: S102
    plt.close("all")
    assert namespace["result"].rendered == [] and len(namespace["rows"]) == N_RUNS


def _execute_notebook(name, monkeypatch, tmp_path) -> dict:
    """Run a notebook's code cells top to bottom at its small size (JAXRAY_NOTEBOOK_SMALL)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    monkeypatch.setenv("JAXRAY_NOTEBOOK_SMALL", "1")
    monkeypatch.setenv("JAXRAY_NOTEBOOK_OUT", str(tmp_path))
    namespace: dict = {}
    for src in _code_cells(ROOT / "notebooks" / name):
        exec(compile(src, name, "exec"), namespace)  # noqa: S102
    plt.close("all")
    return namespace


@pytest.mark.slow  # four integrator compiles (~1 min quiet, several on a loaded machine)
def test_caustic_notebook_executes(monkeypatch, tmp_path):
    """Notebook 3 at 16x16: every method logs a finite error curve, one point per pass, in
    increasing time; on the caustic both photon-mapping methods end below path tracing's MSE."""
    ns = _execute_notebook("03_photons_vs_path.ipynb", monkeypatch, tmp_path)
    curves = ns["curves"]
    assert set(curves) == set(ns["METHODS"])
    for log in curves.values():
        t, e = np.asarray(log).T
        assert len(t) == ns["SPP"] // 4 and np.all(np.diff(t) > 0) and np.all(np.isfinite(e))
    final = {name: log[-1][1] for name, log in curves.items()}
    assert final["SPPM"] < final["path tracing"], final
    assert final["photon map, Gaussian cone"] < final["path tracing"], final


@pytest.mark.slow  # references, photon tracing and two fits (~1 min quiet)
def test_cone_fit_notebook_executes(monkeypatch, tmp_path):
    """Notebook 4 at 16x16: the fit lowers the training MSE, its loss curve starts at the
    initial MSE and ends at the final one, and the files it reads back exist."""
    ns = _execute_notebook("04_cone_fit.ipynb", monkeypatch, tmp_path)
    rep = ns["report"]
    hist = rep["rounds"][0]["history"]
    assert rep["final_mse"] < rep["initial_mse"]
    assert hist[0] == pytest.approx(rep["initial_mse"], rel=1e-3)
    assert rep["rounds"][-1]["history"][-1] == pytest.approx(rep["final_mse"], rel=1e-2)
    assert all(np.isfinite(h) for r in rep["rounds"] for h in r["history"])
    assert (tmp_path / "fit.json").is_file()


def test_docs_example_config_plans(tmp_path):
    """The example in docs/experiments.md is a valid experiment."""
    import re

    import yaml

    from jaxray.config import parse_experiment

    (block,) = re.findall(
        r"```yaml\n(.*?)```", (ROOT / "docs" / "experiments.md").read_text(), re.DOTALL
    )
    cfg = parse_experiment(yaml.safe_load(block), "docs/experiments.md", tmp_path)
    runs, _ = plan(cfg, load_base_scene(cfg), "ref")
    assert {r.method for r in runs} >= {"path"} and len(runs) >= 8


def test_reference_image_file_is_box_downsampled_or_rejected(tmp_path):
    from jaxray import ConfigError
    from jaxray.experiment import reference_image
    from jaxray.io import write_image

    rng = np.random.default_rng(0)
    big = rng.random((16, 16, 3)).astype(np.float32)
    write_image(tmp_path / "ref.exr", big)
    text = BASE.replace("reference: {integrator: path, spp: 4}", "reference: {image: ref.exr}")
    cfg = load_experiment(_write(tmp_path, text + "methods:\n  - {name: a}\n"))
    img, info = reference_image(cfg, load_base_scene(cfg), tmp_path / "out")
    assert info["downsampled"] == 2 and img.shape == (8, 8, 3)
    np.testing.assert_allclose(img[3, 5], big[6:8, 10:12].mean(axis=(0, 1)), rtol=1e-6)
    write_image(tmp_path / "ref.exr", big[:12])
    with pytest.raises(ConfigError, match=r"exp.yaml:4: reference: reference image .* is 16x12"):
        reference_image(cfg, load_base_scene(cfg), tmp_path / "out")


@pytest.mark.skipif(not mitsuba_available(), reason="needs the mitsuba package")
def test_mitsuba_method_is_skipped_for_a_scene_it_cannot_render(tmp_path):
    scene = (ROOT / "configs" / "scenes" / "cornell-box.yaml").read_text()
    scene = scene.replace("box: {type: diffuse, reflectance: [0.45, 0.3, 0.9], two_sided: false}",
                          "box: {type: phong, specular: 0.4, exponent: 30}")  # fmt: skip
    assert "phong" in scene
    (tmp_path / "phong.yaml").write_text(scene)
    text = BASE.replace("cornell-box", "phong.yaml")
    text += "methods:\n  - {name: a}\n  - {name: mi, renderer: mitsuba}\n"
    cfg = load_experiment(_write(tmp_path, text))
    runs, skipped = plan(cfg, load_base_scene(cfg), "ref")
    assert [r.method for r in runs] == ["a"]
    assert [s["method"] for s in skipped] == ["mi"] and "phong" in skipped[0]["reason"].lower()


def test_parameter_axes_reach_the_integrator(tmp_path):
    """A ``params.<field>`` axis sets that field of the integrator class (here PathIntegrator's
    rr_depth, which registry.make accepts as a parameter)."""
    from jaxray.experiment import _settings
    from jaxray.integrators.registry import make

    text = BASE + "methods:\n  - {name: a}\nsweep:\n  params.rr_depth: [2, 3]\n"
    cfg = load_experiment(_write(tmp_path, text))
    scene = load_base_scene(cfg)
    runs, _ = plan(cfg, scene, "ref")
    assert [r.config["params"] for r in runs] == [{"rr_depth": 2}, {"rr_depth": 3}]
    assert [make(_settings(scene, r.config)).rr_depth for r in runs] == [2, 3]


@pytest.mark.slow  # two more compiles of the path tracer (~15 s quiet, ~55 s on a loaded machine)
def test_interrupted_run_resumes_from_its_checkpoint(killed_and_resumed, tmp_path, monkeypatch):
    """A run that dies after pass 2 of 4 continues from its checkpoint: the log keeps the first
    passes, the image equals the uninterrupted render of the same configuration (same key)."""
    import shutil

    import jaxray.experiment as ex

    _, smoke_out, _, _, _ = killed_and_resumed
    text = textwrap.dedent("""\
        name: smoke
        scene: cornell-box
        film: {width: 16, height: 16}
        seed: 0
        reference: {integrator: path, spp: 64, max_depth: 4, cache: CACHE}
        methods:
          - {name: path, integrator: path, max_depth: 4, spp_per_pass: 2, accel: bvh, spp: 8}
        log_points: 4
        snapshots: 2
        """)  # smoke.yaml's path[spp=8, accel=bvh] run, alone
    shutil.copytree(smoke_out / "reference", tmp_path / "cache")  # its cached reference
    cfg = load_experiment(_write(tmp_path, text.replace("CACHE", str(tmp_path / "cache"))))
    out = tmp_path / "out"
    original = ex._Recorder.__call__

    def dies_after_pass_1(self, i, image, stats):
        original(self, i, image, stats)
        if i == 1:
            raise RuntimeError("killed")

    monkeypatch.setattr(ex._Recorder, "__call__", dies_after_pass_1)
    first = run_experiment(cfg, out, log=lambda s: None, checkpoint_every_s=0.0)
    (key,) = first.failed
    folder = out / "runs" / key
    assert (folder / "error.txt").is_file() and (folder / ex.CHECKPOINT).is_file()
    assert not (folder / "result.json").exists()
    monkeypatch.setattr(ex._Recorder, "__call__", original)
    second = run_experiment(cfg, out, log=lambda s: None, checkpoint_every_s=0.0)
    assert second.rendered == [key] and not second.failed
    result = json.loads((folder / "result.json").read_text())
    assert result["stats"]["resumed_from_pass"] == 2
    assert [p["pass"] for p in read_progress(folder)] == [0, 1, 2, 3]
    same = smoke_out / "runs" / key  # the uninterrupted run of this configuration
    np.testing.assert_allclose(read_image(folder / "image.exr"), read_image(same / "image.exr"),
                               rtol=1e-6, atol=1e-7)  # fmt: skip
    for a, b in zip(read_progress(folder), read_progress(same)):
        assert a["spp"] == b["spp"] and a["mse"] == pytest.approx(b["mse"], rel=1e-5)
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        ["config.json", "image.exr", "image.png", "progress.csv", "snapshots.npz", "result.json"]
    )
