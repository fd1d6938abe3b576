"""Long renders survive being killed: checkpoints are atomic, a resumed render equals an
uninterrupted one, and a render whose buffers cannot fit fails up front with the estimate."""

import dataclasses
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import jaxray
from jaxray.io import read_image
from jaxray.render import plan_pass

from .helpers import sphere_cavity


def test_resumed_render_equals_uninterrupted(tmp_path):
    scene = sphere_cavity(albedo=0.5, width=8, height=8)
    full = jaxray.render(scene, spp=32, seed=4, spp_per_pass=8, progress=False).image
    ckpt = tmp_path / "render.ckpt.npz"

    class Stop(Exception):
        pass

    def stop_after_two(i, image, stats):
        if i == 1:
            raise Stop

    with pytest.raises(Stop):
        jaxray.render(
            scene,
            spp=32,
            seed=4,
            spp_per_pass=8,
            progress=False,
            checkpoint=ckpt,
            checkpoint_every_s=0.0,
            callback=stop_after_two,
        )
    assert ckpt.is_file()
    resumed = jaxray.render(scene, spp=32, seed=4, spp_per_pass=8, progress=False, checkpoint=ckpt)
    assert resumed.stats["resumed_from_pass"] == 2
    np.testing.assert_allclose(resumed.image, full, rtol=1e-6)


def test_checkpoint_of_another_render_is_refused(tmp_path):
    scene = sphere_cavity(width=8, height=8)
    ckpt = tmp_path / "c.npz"
    jaxray.render(scene, spp=8, seed=1, progress=False, checkpoint=ckpt)
    with pytest.raises(jaxray.JaxrayError, match="another render"):
        jaxray.render(scene, spp=8, seed=2, progress=False, checkpoint=ckpt)


def test_memory_guard_names_the_estimate():
    scene = jaxray.load_scene("cornell-box")
    huge = scene.replace(camera=dataclasses.replace(scene.camera, width=200_000, height=200_000))
    with pytest.raises(jaxray.JaxrayError, match=r"200000x200000 needs about .* GiB"):
        plan_pass(huge, 64, 4)
    # Within budget it lowers the samples per pass instead of failing.
    assert plan_pass(scene, 64, 16, budget=256 * 256 * 4 * 640) == 4


def test_cli_killed_mid_render_resumes(tmp_path):
    """SIGKILL a real CLI render; the output folder then holds no image and a valid checkpoint,
    and running the same command again finishes from it."""
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "jaxray.cli",
        "render",
        "cornell-box",
        "--out",
        str(out),
        "--spp",
        "400",
        "--width",
        "16",
        "--height",
        "16",
        "--no-progress",
        "--checkpoint-every",
        "0",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    ckpt = out / "checkpoint.npz"
    deadline = time.time() + 120
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert ckpt.exists(), proc.stderr.read().decode()
    assert not (out / "image.exr").exists()
    assert not [p for p in os.listdir(out) if p.endswith(".tmp")]
    with np.load(ckpt) as z:
        done = int(z["passes"])
    assert 0 < done < 100
    code = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert code.returncode == 0, code.stderr
    assert f"resumed from pass {done} of 100" in code.stdout, code.stdout  # the last saved pass
    assert not ckpt.exists()
    img = read_image(out / "image.exr")
    assert np.isfinite(img).all() and img.mean() > 0


def test_progressive_callbacks_at_chosen_passes_see_the_renders_of_fewer_samples(tmp_path):
    """Passes between callbacks are enqueued without waiting; the running mean handed to the
    callback after pass k is exactly the image of a render of (k + 1) passes, and the final image
    is the one of a render without callbacks."""
    # 8 samples per pass on the scene of test_resumed_render_equals_uninterrupted: its compiled
    # pass program is reused (4 per pass compiled a second path tracer for this test alone).
    scene = sphere_cavity(albedo=0.5, width=8, height=8)
    kw = {"seed": 4, "spp_per_pass": 8, "progress": False}
    full = jaxray.render(scene, spp=64, **kw)
    assert full.stats["waits"] == 1 and full.stats["passes"] == 8
    calls = []
    r = jaxray.render(scene, spp=64, callback=lambda i, img, s: calls.append((i, img.copy(), s)),
                      callback_at=lambda n: {0, 3, n - 1}, **kw)  # fmt: skip
    assert [c[0] for c in calls] == [0, 3, 7] and r.stats["waits"] == 3
    np.testing.assert_array_equal(r.image, full.image)
    np.testing.assert_array_equal(calls[-1][1], full.image)
    np.testing.assert_array_equal(calls[1][1], jaxray.render(scene, spp=32, **kw).image)
    assert [c[2]["spp"] for c in calls] == [8, 32, 64]
    times = [c[2]["time_s"] for c in calls]
    assert 0 < times[0] < times[1] < times[2] == r.stats["time_s"]
    # A checkpoint saved after every pass calls back after every pass too (the experiment
    # runner saves its progressive log with each checkpoint).
    seen = []
    jaxray.render(scene, spp=64, callback=lambda i, img, s: seen.append(i),
                  callback_at=lambda n: {n - 1}, checkpoint=tmp_path / "c.npz",
                  checkpoint_every_s=0.0, **kw)  # fmt: skip
    assert seen == list(range(8))


def test_seed_outside_int32_is_refused():
    scene = sphere_cavity(width=8, height=8)
    with pytest.raises(jaxray.JaxrayError, match="seed"):
        jaxray.render(scene, spp=1, seed=2**31, progress=False)
