"""The ``jaxray render`` command: outputs, refusal to overwrite, exit code 2 on bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from jaxray.cli import main
from jaxray.io import read_image

SMALL = ["--spp", "2", "--width", "12", "--height", "10", "--no-progress"]


def test_render_writes_image_and_metadata(tmp_path):
    out = tmp_path / "demo"
    assert main(["render", "cornell-box", "--out", str(out), *SMALL]) == 0
    img = read_image(out / "image.exr")
    assert img.shape == (10, 12, 3) and np.isfinite(img).all() and img.mean() > 0
    assert read_image(out / "image.png").shape == (10, 12, 3)
    meta = json.loads((out / "render.json").read_text())
    assert meta["config"]["spp"] == 2 and meta["config"]["width"] == 12
    for key in ("time_s", "compile_s", "spp", "samples_per_s"):
        assert key in meta["stats"]
    assert meta["versions"]["jax"] != "0.10.2"
    assert sorted(p.name for p in out.iterdir()) == ["image.exr", "image.png", "render.json"]

    # A second run refuses to replace the result, and leaves it untouched.
    before = (out / "image.exr").read_bytes()
    assert main(["render", "cornell-box", "--out", str(out), *SMALL]) == 2
    assert (out / "image.exr").read_bytes() == before
    assert (
        main(["render", "cornell-box", "--out", str(out), "--overwrite", "--seed", "3", *SMALL])
        == 0
    )
    assert (out / "image.exr").read_bytes() != before


@pytest.mark.parametrize(
    "args, message",
    [
        (["no/such/scene.yaml"], "no/such/scene.yaml"),
        (["not-a-builtin-scene"], "not-a-builtin-scene"),
    ],
)
def test_bad_scene_exits_2_and_writes_nothing(tmp_path, capsys, args, message):
    out = tmp_path / "never"
    assert main(["render", *args, "--out", str(out), *SMALL]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_malformed_yaml_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("camera: [unclosed\n")
    out = tmp_path / "never"
    assert main(["render", str(bad), "--out", str(out), *SMALL]) == 2
    assert str(bad) in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize("flag", [["--spp", "0"], ["--spp", "-3"], ["--width", "0"]])
def test_non_positive_values_are_rejected(tmp_path, flag):
    with pytest.raises(SystemExit) as e:
        main(["render", "cornell-box", "--out", str(tmp_path / "x"), *flag])
    assert e.value.code == 2
    assert not (tmp_path / "x").exists()


def test_console_exit_code_is_2(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxray.cli",
            "render",
            str(tmp_path / "missing.xml"),
            "--out",
            str(tmp_path / "o"),
        ],
        check=False,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "missing.xml" in proc.stderr and "Traceback" not in proc.stderr


def test_integrator_parameters_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "depth"
    args = ["render", "cornell-box", "--out", str(out), "--width", "8", "--height", "8",
            "--spp", "1", "--no-progress", "--integrator", "raycast", "--param", "mode=depth"]
    assert main(args) == 0
    img = read_image(out / "image.exr")
    # the Cornell box is closed behind the camera's view: every pixel sees a wall at 500-1600 mm
    assert np.all(img[..., 0] == img[..., 1]) and 400 < img.min() and img.max() < 2000
    meta = json.loads((out / "render.json").read_text())
    assert ["mode", "depth"] in meta["config"]["integrator"]["params"]
    bad = tmp_path / "bad"
    assert main([*args[:3], str(bad), *args[4:-1], "bogus=1"]) == 2
    assert "bogus" in capsys.readouterr().err and not bad.exists()
    assert main([*args[:3], str(bad), *args[4:-1], "novalue"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err and not bad.exists()
