"""Cross-check of the non-diffuse BSDFs inside the path tracer against Mitsuba 3 (scalar_rgb):
the measured Cornell box with its large block in rough gold and its small block in glass (or a
smooth conductor), loaded from the same Mitsuba XML by both renderers."""

import numpy as np
import pytest

import jaxray
from jaxray.data import data_path

mi = pytest.importorskip("mitsuba", reason="mitsuba not installed (pip install -e '.[peers]')")
pytestmark = pytest.mark.mitsuba

RES = 32

VARIANTS = {
    "gold_glass": (
        '<bsdf type="roughconductor" id="large"><string name="material" value="Au"/>'
        '<string name="distribution" value="ggx"/><float name="alpha" value="0.15"/></bsdf>',
        '<bsdf type="dielectric" id="small"><float name="int_ior" value="1.5"/></bsdf>',
    ),
    "beckmann_copper_mirror": (
        '<bsdf type="roughconductor" id="large"><string name="material" value="Cu"/>'
        '<float name="alpha" value="0.3"/></bsdf>',
        '<bsdf type="conductor" id="small"><string name="material" value="Ag"/></bsdf>',
    ),
}


def _scene_xml(tmp_path, large: str, small: str):
    root = data_path("cornell", "mitsuba3_cbox")
    if not root.exists():
        pytest.skip(f"needs {root} (set JAXRAY_DATA to the data folder)")
    shapes = (root / "fragments" / "shapes.xml").read_text()
    shapes = shapes.replace('value="meshes/', f'value="{root}/meshes/')
    shapes = shapes.replace(
        'cbox_smallbox.obj"/>\n        <ref id="box"/>', 'cbox_smallbox.obj"/>\n        <ref id="small"/>'
    ).replace('cbox_largebox.obj"/>\n        <ref id="box"/>', 'cbox_largebox.obj"/>\n        <ref id="large"/>')
    assert 'id="small"' in shapes and 'id="large"' in shapes
    body = shapes.split(">", 1)[1].rsplit("</scene>", 1)[0]
    xml = tmp_path / "cbox-materials.xml"
    xml.write_text(
        f'<scene version="3.0.0">\n<include filename="{root}/fragments/base.xml"/>\n'
        f'<include filename="{root}/fragments/bsdfs-rgb.xml"/>\n{large}\n{small}\n'
        '<emitter type="area" id="area-emitter"><rgb name="radiance" value="18.387, 10.9873, 2.75357"/></emitter>\n'
        f"{body}\n</scene>\n"
    )
    return xml


@pytest.mark.parametrize(
    "variant",
    ["gold_glass", pytest.param("beckmann_copper_mirror", marks=pytest.mark.slow)],
)
def test_materials_cornell_box_agrees_with_mitsuba(tmp_path, variant):
    xml = _scene_xml(tmp_path, *VARIANTS[variant])
    mi.set_variant("scalar_rgb")
    ref = mi.render(mi.load_file(str(xml), res=RES, spp=4096, max_depth=8), spp=4096, seed=3)
    ref = np.asarray(ref)[..., :3]
    scene = jaxray.load_scene(xml, variables={"res": RES, "max_depth": 8})
    ours = jaxray.render(scene, spp=1024, seed=9, progress=False)
    assert ours.stats["nonfinite_samples"] == 0
    img = ours.image
    np.testing.assert_allclose(img.mean((0, 1)), ref.mean((0, 1)), rtol=0.02)
    blocks = lambda im: im.reshape(4, RES // 4, 4, RES // 4, 3).mean((1, 3))
    lum = lambda x: x @ np.array([0.2126, 0.7152, 0.0722])
    np.testing.assert_allclose(lum(blocks(img)), lum(blocks(ref)), rtol=0.06, atol=2e-3)
