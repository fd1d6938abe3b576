"""Multi-process rendering (jax.distributed, gloo collectives on CPU): two processes with one
device each render exactly the image one process renders, and only the main process writes."""

import os
import socket
import subprocess
import sys

import numpy as np

from jaxray.io import read_image

ARGS = ["render", "cornell-box", "--spp", "4", "--width", "16", "--height", "12", "--no-progress"]


def _env(**extra):
    env = dict(os.environ, JAXRAY_HOST_DEVICES="1", **extra)
    env.pop("XLA_FLAGS", None)
    return env


def _cli(out, env):
    cmd = [sys.executable, "-m", "jaxray.cli", *ARGS, "--out", str(out)]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_two_processes_render_the_one_process_image(tmp_path):
    coordinator = f"127.0.0.1:{_free_port()}"
    procs = [
        _cli(tmp_path / "two", _env(JAXRAY_COORDINATOR=coordinator, JAXRAY_NUM_PROCESSES="2",
                                    JAXRAY_PROCESS_ID=str(i)))
        for i in range(2)
    ]
    single = _cli(tmp_path / "one", _env())
    outs = []
    for p in [*procs, single]:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-3000:]
        outs.append(out)
    assert "on 2 device(s)" in outs[0] and "wrote" not in outs[1]  # the main process writes
    assert "on 1 device(s)" in outs[2]
    two = read_image(tmp_path / "two" / "image.exr")
    one = read_image(tmp_path / "one" / "image.exr")
    assert two.shape == (12, 16, 3) and one.max() > 0
    np.testing.assert_array_equal(two, one)


def test_incomplete_process_environment_is_a_clear_error(tmp_path):
    p = _cli(tmp_path / "x", _env(JAXRAY_COORDINATOR="127.0.0.1:1"))
    _, err = p.communicate(timeout=300)
    assert p.returncode == 2
    assert "JAXRAY_NUM_PROCESSES, JAXRAY_PROCESS_ID not set" in err
    assert not (tmp_path / "x").exists()
