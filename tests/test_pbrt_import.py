"""pbrt-v4 import: Bitterli's Cornell box (values read from the file, orientation, a render against
Tungsten's reference), every supported directive on small scenes, and malformed files
(``tests/data/bad/pbrt/*.pbrt``, each with ``# expect:`` lines) raising SceneError with file:line."""

from __future__ import annotations

import dataclasses
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxray import data as jdata
from jaxray._errors import SceneError
from jaxray.scene import load_scene
from jaxray.scene import shapes as shp
from jaxray.scene.pbrt import load_pbrt, tokenize

BITTERLI = ("cornell", "bitterli_cornell-box")
BAD = Path(__file__).parent / "data" / "bad" / "pbrt"
BAD_PBRT = sorted(BAD.glob("*.pbrt"))
LIGHT = 'LightSource "point" "rgb I" [1 1 1]\n'
TRI = 'Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2]\n'


def _write(tmp_path: Path, text: str, name: str = "scene.pbrt") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def _winding(v, f) -> np.ndarray:
    n = shp.face_normals(v, f)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# ------------------------------------------------------------------------------ Bitterli's box
@pytest.fixture(scope="module")
def bitterli() -> Path:
    return jdata.require_data(*BITTERLI, "scene-v4.pbrt")


def _file_meshes(path: Path):
    """(material, P, indices, N) of every trianglemesh, read with a regex (independent of pbrt.py)."""
    text = path.read_text()
    out = []

    def arr(block: str, key: str) -> np.ndarray:
        return np.array(re.search(rf'"{key}" \[([^\]]*)\]', block).group(1).split(), float)

    for block in re.split(r"\n\s*NamedMaterial ", text)[1:]:
        name = block.split('"')[1]
        out.append((name, arr(block, "point3 P").reshape(-1, 3),
                    arr(block, "integer indices").reshape(-1, 3), arr(block, "normal N").reshape(-1, 3)))  # fmt: skip
    return out


@pytest.mark.data
def test_bitterli_fields_match_the_file(bitterli):
    scene = load_scene(bitterli)
    text = bitterli.read_text()
    mats = dict(re.findall(r'MakeNamedMaterial "(\w+)"\s+"string type" \[ "diffuse" \]\s+'
                           r'"rgb reflectance" \[ ([^\]]*)\]', text))  # fmt: skip
    assert len(mats) == 8
    for name, rgb in mats.items():
        m = scene.materials[name]
        assert (m.type, m.two_sided) == ("diffuse", True)
        assert m.reflectance == tuple(float(x) for x in rgb.split())
    assert scene.materials["LeftWall"].reflectance == (0.63, 0.065, 0.05)

    meshes = _file_meshes(bitterli)
    assert [s.material for s in scene.shapes] == [m[0] for m in meshes]
    assert scene.num_triangles == sum(len(m[2]) for m in meshes) == 5 * 2 + 2 * 12 + 2
    for s, (_, P, idx, N) in zip(scene.shapes, meshes):
        np.testing.assert_allclose(s.vertices, P, atol=1e-6)  # world = object space, order kept
        # faces as in the file, re-wound only where the winding disagrees with the file's normals
        np.testing.assert_array_equal(np.sort(s.faces, axis=1), np.sort(idx.astype(int), axis=1))
        assert (
            np.einsum("ij,ij->i", _winding(s.vertices, s.faces), N[idx.astype(int)[:, 0]]) > 0.99
        ).all()

    (light,) = [s for s in scene.shapes if s.emission is not None]
    assert light.emission == (17.0, 12.0, 4.0) and light.material == "Light"
    np.testing.assert_allclose(light.vertices[:, 1], 1.98)
    np.testing.assert_allclose(_winding(light.vertices, light.faces), [[0, -1, 0]] * 2, atol=1e-6)
    assert scene.point_lights == ()

    c = scene.camera
    assert (c.width, c.height, c.fov, c.fov_axis) == (1024, 1024, 19.5, "smaller")
    assert scene.spp == 64
    assert scene.integrator.max_depth == 65 + 1  # pbrt maxdepth counts bounces
    # Transform [1 0 0 0 0 1 0 0 0 0 -1 0 0 -1 6.8 1] is camera-from-world (column-major): the
    # camera sits at (0, 1, 6.8) and looks down -z; image-left (camera +x) is world -x.
    np.testing.assert_allclose(c.to_world[:3, 3], [0, 1, 6.8])
    np.testing.assert_allclose(c.to_world[:3, 2], [0, 0, -1])
    np.testing.assert_allclose(c.to_world[:3, 1], [0, 1, 0])
    np.testing.assert_allclose(c.to_world[:3, 0], [-1, 0, 0])
    assert np.linalg.det(c.to_world[:3, :3]) > 0


@pytest.mark.data
def test_bitterli_red_wall_is_on_the_left_by_geometry(bitterli):
    """Project the red (LeftWall) and green (RightWall) wall centres with jaxray's camera model."""
    scene = load_scene(bitterli)
    c = scene.camera
    inv = np.linalg.inv(c.to_world)
    cols = {}
    for s in scene.shapes:
        if s.material in ("LeftWall", "RightWall"):
            p = inv @ np.append(s.vertices.mean(axis=0), 1.0)
            t = np.tan(np.radians(c.fov) / 2)
            # jaxray: x_cam = (1 - 2 * column / width) * t * z  ->  column
            cols[s.material] = (1 - p[0] / (p[2] * t)) / 2 * c.width
    assert cols["LeftWall"] < c.width / 2 < cols["RightWall"]


def _downsample(img: np.ndarray, res: int) -> np.ndarray:
    k = img.shape[0] // res
    return img[: res * k, : res * k].reshape(res, k, res, k, -1).mean(axis=(1, 3))


def _render_vs_tungsten(bitterli: Path, res: int, spp: int):
    import jaxray
    from jaxray import metrics
    from jaxray.io import read_image

    scene = load_scene(bitterli)
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=res, height=res))
    img = jaxray.render(scene, spp=spp, seed=3, progress=False).image
    ref = _downsample(read_image(bitterli.parent / "TungstenRender.exr")[..., :3], res)
    return img, ref, metrics.psnr(img, ref)


@pytest.mark.data
def test_bitterli_render_agrees_with_tungsten(bitterli):
    img, ref, psnr = _render_vs_tungsten(bitterli, 32, 64)
    np.testing.assert_allclose(img.mean((0, 1)), ref.mean((0, 1)), rtol=0.03)
    assert psnr > 44.0, psnr  # measured 47.3 dB (peak = the light's radiance, as metrics.psnr)
    # not mirrored: red wall in the left columns, green wall in the right ones
    left, right = img[8:24, :3].mean((0, 1)), img[8:24, -3:].mean((0, 1))
    assert left[0] > 3 * left[1] and right[1] > 2 * right[0]
    from jaxray import metrics

    assert metrics.psnr(img[:, ::-1], ref) < psnr - 3


@pytest.mark.data
@pytest.mark.slow
def test_bitterli_render_agrees_with_tungsten_128():
    """128x128, 1024 spp (about 12 min on 2 cores): measured 61.9 dB (seed 0). About 95% of the remaining
    squared error lies on the light and the pixel rows next to it: Tungsten (and the file's
    ``PixelFilter "triangle"``) spread the light's edges with a 1-pixel tent at 1024x1024, jaxray
    box-filters (Mitsuba with a box filter: 62.7 dB at 1024 spp; with a tent at 1024x1024,
    downsampled: 70.6 dB). Run with ``pytest -m slow -s -k tungsten_128`` to see the numbers."""
    bitterli = jdata.require_data(*BITTERLI, "scene-v4.pbrt")
    img, ref, psnr = _render_vs_tungsten(bitterli, 128, 1024)
    print(f"PSNR vs TungstenRender.exr at 128x128, 1024 spp: {psnr:.2f} dB; mean ratio "
          f"{np.round(img.mean((0, 1)) / ref.mean((0, 1)), 4)}")  # fmt: skip
    np.testing.assert_allclose(img.mean((0, 1)), ref.mean((0, 1)), rtol=0.005)
    assert psnr > 59.0, psnr


@pytest.mark.data
@pytest.mark.mitsuba
def test_bitterli_in_mitsuba_agrees_with_tungsten(bitterli):
    """The import rendered by an independent renderer (via jaxray.interop) matches Tungsten."""
    mi = pytest.importorskip("mitsuba")
    from jaxray import metrics
    from jaxray.interop import to_mitsuba
    from jaxray.io import read_image

    mi.set_variant("scalar_rgb")
    scene = load_scene(bitterli)
    scene = scene.replace(camera=dataclasses.replace(scene.camera, width=64, height=64))
    d, unsupported = to_mitsuba(scene)
    assert unsupported == []
    img = np.asarray(mi.render(mi.load_dict(d), spp=256, seed=2))[..., :3]
    ref = _downsample(read_image(bitterli.parent / "TungstenRender.exr")[..., :3], 64)
    np.testing.assert_allclose(img.mean((0, 1)), ref.mean((0, 1)), rtol=0.02)
    assert metrics.psnr(img, ref) > 35.0


# ------------------------------------------------------------------------------ tokenizer
def test_tokenizer_strings_brackets_comments_lines():
    toks = tokenize('Shape "tri mesh" # comment "not a string"\n  [1 -2.5e3\n"a\\"b"]#c\n', "f")
    assert [(t.kind, t.text, t.line) for t in toks] == [
        ("word", "Shape", 1), ("string", "tri mesh", 1), ("[", "[", 2), ("word", "1", 2),
        ("word", "-2.5e3", 2), ("string", 'a"b', 3), ("]", "]", 3),
    ]  # fmt: skip


# ------------------------------------------------------------------------------ directives
def test_defaults_and_options(tmp_path):
    s = load_pbrt(_write(tmp_path, "WorldBegin\n" + LIGHT + TRI))
    c = s.camera
    assert (c.width, c.height, c.fov, c.fov_axis) == (1280, 720, 90.0, "smaller")
    assert (s.spp, s.integrator.max_depth) == (16, 6)  # pbrt defaults: 16 spp, maxdepth 5
    (m,) = s.materials.values()
    assert m.reflectance == (0.5, 0.5, 0.5) and m.two_sided

    s = load_pbrt(
        _write(
            tmp_path,
            """
        Sampler "stratified" "integer xsamples" 3 "integer ysamples" [5] "bool jitter" false
        Integrator "volpath" "integer maxdepth" [0]
        Film "rgb" "integer xresolution" [40] "integer yresolution" [30] "string filename" "x.exr"
        Camera "perspective" "float fov" 30
        WorldBegin
        """
            + LIGHT
            + TRI,
        )
    )
    assert (s.spp, s.integrator.max_depth) == (15, 1)
    assert (s.camera.width, s.camera.height, s.camera.fov) == (40, 30, 30.0)


def test_lookat_is_not_mirrored(tmp_path):
    """pbrt's LookAt puts up x dir at the image's right; jaxray's camera +x is the image's left."""
    s = load_pbrt(_write(tmp_path, "LookAt 0 0 -5  0 0 0  0 1 0\nCamera \"perspective\"\n"
                         "WorldBegin\n" + LIGHT + TRI))  # fmt: skip
    np.testing.assert_allclose(s.camera.to_world[:3, :], [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -5]],
                               atol=1e-12)  # fmt: skip
    # `Scale -1 1 1` before LookAt (the usual pbrt idiom for right-handed data) gives Mitsuba's lookat
    s = load_pbrt(_write(tmp_path, "Scale -1 1 1\nLookAt 1 2 -5  0 1 0  0 1 0\nCamera \"perspective\"\n"
                         "WorldBegin\n" + LIGHT + TRI))  # fmt: skip
    np.testing.assert_allclose(
        s.camera.to_world, shp.lookat([1, 2, -5], [0, 1, 0], [0, 1, 0]), atol=1e-12
    )


def test_transform_directives_compose_like_pbrt(tmp_path):
    s = load_pbrt(
        _write(
            tmp_path,
            """
        WorldBegin
        """
            + LIGHT
            + """
        Translate 1 2 3
        Rotate 90 0 0 1
        Scale 2 2 2
        ConcatTransform [1 0 0 0  0 1 0 0  0 0 1 0  5 0 0 1]
        """
            + TRI
            + """
        Transform [1 0 0 0  0 1 0 0  0 0 1 0  0 0 7 1]
        """
            + TRI,
        )
    )
    # pbrt post-multiplies: CTM = T R S C, applied to points as CTM @ p; matrices are column-major
    ctm = (
        shp.translate([1, 2, 3])
        @ shp.rotate([0, 0, 1], 90)
        @ shp.scale(2)
        @ shp.translate([5, 0, 0])
    )
    tri = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    np.testing.assert_allclose(s.shapes[0].vertices, shp.transform_points(ctm, tri), atol=1e-5)
    np.testing.assert_allclose(s.shapes[1].vertices, tri + [0, 0, 7], atol=1e-6)


def test_attributes_restore_state_and_area_lights(tmp_path):
    s = load_pbrt(
        _write(
            tmp_path,
            """
        WorldBegin
        MakeNamedMaterial "red" "string type" "diffuse" "rgb reflectance" [0.8 0.1 0.1]
        NamedMaterial "red"
        AttributeBegin
          Translate 0 0 5
          Material "diffuse" "rgb reflectance" [0.2 0.3 0.4]
          AreaLightSource "diffuse" "rgb L" [2 4 6] "float scale" 0.5
          """
            + TRI
            + """
        AttributeEnd
        """
            + TRI
            + """
        TransformBegin
          Translate 0 3 0
          """
            + TRI
            + """
        TransformEnd
        """
            + TRI,
        )
    )
    a, b, c, d = s.shapes
    assert a.emission == (1.0, 2.0, 3.0) and s.materials[a.material].reflectance == (0.2, 0.3, 0.4)
    assert b.emission is None and b.material == "red" and b.vertices[:, 2].max() == 0
    assert c.vertices[:, 1].min() == 3 and d.vertices[:, 1].min() == 0
    assert len({a.name, b.name, c.name, d.name}) == 4


def test_orientation_winding_normals_and_reverse(tmp_path):
    up = _write(
        tmp_path,
        "WorldBegin\n"
        + LIGHT
        + """
        AttributeBegin
          AreaLightSource "diffuse" "rgb L" [1 1 1]
          """
        + TRI
        + """
          ReverseOrientation
          """
        + TRI
        + """
          Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2]
              "normal N" [0 0 -1 0 0 -1 0 0 -1]
          Scale 1 1 -1
          """
        + TRI
        + """
        AttributeEnd
        """,
    )
    s = load_pbrt(up)
    fronts = [_winding(x.vertices, x.faces)[0, 2] for x in s.shapes]
    # winding +z; reversed; N (-z) decides, flipped by ReverseOrientation to +z
    assert fronts[0] == pytest.approx(1) and fronts[1] == pytest.approx(-1)
    assert fronts[2] == pytest.approx(1)
    # mirrored by z -> -z: the transformed object front (+z -> -z) flipped by ReverseOrientation: +z
    assert fronts[3] == pytest.approx(1)


def test_sphere_point_light_plymesh_and_include(tmp_path):
    import trimesh

    (tmp_path / "geo").mkdir()
    trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False).export(
        tmp_path / "geo" / "tri.ply"
    )
    _write(tmp_path, 'Shape "plymesh" "string filename" "geo/tri.ply"\n', "geo/part.pbrt")
    s = load_pbrt(
        _write(
            tmp_path,
            """
        WorldBegin
        Translate 0 1 0
        LightSource "point" "rgb I" [10 20 30] "point3 from" [1 2 3] "float scale" 2
        AttributeBegin
          Translate 5 0 0
          Shape "sphere" "float radius" 2
        AttributeEnd
        Include "geo/part.pbrt"
        """,
        )
    )
    (light,) = s.point_lights
    assert light.position == (1.0, 3.0, 3.0) and light.intensity == (20.0, 40.0, 60.0)
    sphere, ply = s.shapes
    r = np.linalg.norm(sphere.vertices - [5, 1, 0], axis=1)
    np.testing.assert_allclose(r, 2.0, rtol=1e-6)
    assert (np.einsum("ij,ij->i", _winding(sphere.vertices, sphere.faces),
                      sphere.vertices[sphere.faces].mean(1) - [5, 1, 0]) > 0).all()  # fmt: skip
    assert ply.name == "tri"
    np.testing.assert_allclose(ply.vertices, [[0, 1, 0], [1, 1, 0], [0, 2, 0]])


def test_coordinate_systems(tmp_path):
    s = load_pbrt(
        _write(
            tmp_path,
            """
        LookAt 0 0 -5  0 0 0  0 1 0
        Camera "perspective"
        WorldBegin
        """
            + LIGHT
            + """
        CoordSysTransform "camera"
        """
            + TRI,
        )
    )
    np.testing.assert_allclose(s.shapes[0].vertices[0], [0, 0, -5], atol=1e-6)


# ------------------------------------------------------------------------------ bad input
def _expectations(path: Path) -> list[str]:
    return [l.split("# expect:", 1)[1].strip() for l in path.read_text().splitlines()
            if l.startswith("# expect:")]  # fmt: skip


def test_every_bad_pbrt_file_has_expectations():
    assert len(BAD_PBRT) >= 12
    for p in BAD_PBRT:
        assert _expectations(p), f"{p.name} has no '# expect:' line"


@pytest.mark.parametrize("path", BAD_PBRT, ids=[p.stem for p in BAD_PBRT])
def test_bad_pbrt_raises_scene_error(path: Path):
    with pytest.raises(SceneError) as info:
        load_scene(path)
    msg = str(info.value)
    assert msg.startswith(str(path)), msg
    for expected in _expectations(path):
        assert expected in msg, f"{expected!r} not in {msg!r}"


def test_error_in_included_file_names_that_file(tmp_path):
    inc = _write(tmp_path, '\n\nShape "cone"\n', "inc.pbrt")
    with pytest.raises(SceneError, match=re.escape(f"{inc}:3: Shape \"cone\": shape type 'cone'")):
        load_pbrt(_write(tmp_path, "WorldBegin\n" + LIGHT + 'Include "inc.pbrt"\n'))


def test_material_hook_names_supported_types(tmp_path):
    for typ in ("dielectric", "conductor", "coateddiffuse"):
        with pytest.raises(SceneError, match=f"material type '{typ}' is not supported yet"):
            load_pbrt(_write(tmp_path, f'WorldBegin\nMaterial "{typ}"\n' + LIGHT + TRI))
    with pytest.raises(SceneError, match="unknown material type 'plastic'"):
        load_pbrt(_write(tmp_path, 'WorldBegin\nMaterial "plastic"\n' + LIGHT + TRI))


SMALL = """LookAt 0 1 -4  0 1 0  0 1 0
Camera "perspective" "float fov" [40]
Film "rgb" "integer xresolution" [8] "integer yresolution" [6]
Sampler "independent" "integer pixelsamples" 4
Integrator "path" "integer maxdepth" [3]
WorldBegin
MakeNamedMaterial "white" "string type" "diffuse" "rgb reflectance" [0.7 0.7 0.7]
AttributeBegin
  Translate 0 2 0
  ReverseOrientation
  AreaLightSource "diffuse" "rgb L" [5 5 5] "float scale" 2
  Shape "sphere" "float radius" 0.2
AttributeEnd
NamedMaterial "white"
Shape "trianglemesh" "point3 P" [-1 0 -1 1 0 -1 1 0 1 -1 0 1] "integer indices" [0 1 2 0 2 3]
    "normal N" [0 1 0 0 1 0 0 1 0 0 1 0]
LightSource "point" "rgb I" [1 1 1] "point3 from" [0 1.5 0]
"""


def test_small_scene_loads():
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        s = load_pbrt(_write(Path(d), SMALL))
    assert (s.camera.width, s.camera.height, s.spp, s.integrator.max_depth) == (8, 6, 4, 4)
    assert s.shapes[0].emission == (10.0, 10.0, 10.0)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_corrupted_files_raise_only_scene_error(tmp_path, data):
    """Random token deletions, duplications and replacements never escape as another exception."""
    toks = re.findall(r'"[^"]*"|\[|\]|[^\s\[\]"]+|\n', SMALL)
    for _ in range(data.draw(st.integers(1, 4))):
        k = data.draw(st.integers(0, len(toks) - 1))
        op = data.draw(st.sampled_from(["delete", "duplicate", "replace"]))
        if op == "delete":
            del toks[k]
        elif op == "duplicate":
            toks.insert(k, toks[k])
        else:
            toks[k] = data.draw(st.sampled_from(['"', "[", "]", "-1", "0", "1e40", "nan", '"float x"',
                                                 "true", '""', "AttributeEnd", "WorldBegin", "#"]))  # fmt: skip
    path = _write(tmp_path, " ".join(toks))
    try:
        load_pbrt(path)
    except SceneError as e:
        assert str(e).startswith(str(path)) or "include" in str(e).lower(), str(e)
