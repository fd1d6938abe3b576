"""Cross-check against an independent renderer: Mitsuba 3 (scalar_rgb, no LLVM needed) renders the
measured Cornell box; jaxray's built-in ``cornell-box`` must agree in expectation."""

import dataclasses

import numpy as np
import pytest

import jaxray

mi = pytest.importorskip("mitsuba", reason="mitsuba not installed (pip install -e '.[peers]')")
pytestmark = pytest.mark.mitsuba

RES = 32


@pytest.fixture(scope="module")
def mitsuba_image():
    from jaxray.data import data_path

    xml = data_path("cornell", "mitsuba3_cbox", "cbox-rgb.xml")
    if not xml.exists():
        pytest.skip(f"needs {xml} (set JAXRAY_DATA to the data folder)")
    mi.set_variant("scalar_rgb")
    scene = mi.load_file(str(xml), res=RES, spp=4096, max_depth=6)
    return np.asarray(mi.render(scene, spp=4096, seed=11))[..., :3]


def test_cornell_box_agrees_with_mitsuba(mitsuba_image):
    scene = jaxray.load_scene("cornell-box")
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=RES, height=RES))
    ours = jaxray.render(scene, spp=1024, seed=5, progress=False).image
    assert ours.shape == mitsuba_image.shape
    # Whole image and 4x4 blocks of 8x8 pixels: the noise of a block mean is < 1% here.
    np.testing.assert_allclose(ours.mean((0, 1)), mitsuba_image.mean((0, 1)), rtol=0.01)
    blocks = lambda im: im.reshape(4, RES // 4, 4, RES // 4, 3).mean((1, 3))
    a, b = blocks(ours), blocks(mitsuba_image)
    lum = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(lum(a), lum(b), rtol=0.04, atol=1e-3)
