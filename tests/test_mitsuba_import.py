"""Mitsuba 3 XML import: cbox-rgb.xml against values read straight from its files (and against
Mitsuba itself when installed), the supported subset on small scenes, and errors with file:line."""

from __future__ import annotations

import textwrap
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from jaxray import data as jdata
from jaxray._errors import SceneError
from jaxray.scene import load_scene
from jaxray.scene import shapes as shp
from jaxray.scene.mitsuba_xml import load_mitsuba_xml

CBOX = ("cornell", "mitsuba3_cbox")


def _nums(s: str) -> tuple[float, ...]:
    return tuple(float(x) for x in s.replace(",", " ").split())


def _canon(v, f) -> list:
    tri = np.asarray(v, np.float64)[np.asarray(f)].round(3)
    out = []
    for t in ([tuple(p) for p in t] for t in tri):
        k = min(range(3), key=lambda i: t[i])
        out.append(tuple(t[(k + j) % 3] for j in range(3)))
    return sorted(out)


@pytest.fixture(scope="module")
def cbox_xml() -> Path:
    return jdata.require_data(*CBOX, "cbox-rgb.xml")


# ------------------------------------------------------------------------------ cbox-rgb.xml
@pytest.mark.data
def test_cbox_fields_match_the_xml_files(cbox_xml):
    scene = load_scene(cbox_xml)
    folder = cbox_xml.parent
    base = ET.parse(folder / "fragments" / "base.xml").getroot()
    bsdfs = ET.parse(folder / "fragments" / "bsdfs-rgb.xml").getroot()
    emitter = ET.parse(cbox_xml).getroot().find("emitter")

    defaults = {d.get("name"): d.get("value") for d in base.iter("default")}
    assert scene.spp == int(defaults["spp"]) == 256  # the file's default, not overridden
    assert scene.camera.width == scene.camera.height == int(defaults["res"])
    assert scene.integrator.max_depth == int(defaults["max_depth"])

    for b in bsdfs.iter("bsdf"):
        m = scene.materials[b.get("id")]
        assert (m.type, m.two_sided) == (b.get("type"), False)
        assert m.reflectance == _nums(b.find("rgb").get("value"))
    light = next(s for s in scene.shapes if s.emission is not None)
    assert light.emission == _nums(emitter.find("rgb").get("value"))
    assert light.name == "cbox_luminaire" and light.material == "light"

    sensor = base.find("sensor")
    floats = {f.get("name"): float(f.get("value")) for f in sensor.iter("float")}
    cam = scene.camera
    assert (cam.fov, cam.near_clip, cam.far_clip) == (
        floats["fov"],
        floats["near_clip"],
        floats["far_clip"],
    )
    assert cam.fov_axis == sensor.find("string").get("value") == "smaller"
    la = sensor.find("transform/lookat")
    o, t, u = (_nums(la.get(k)) for k in ("origin", "target", "up"))
    np.testing.assert_allclose(cam.to_world, shp.lookat(o, t, u))
    np.testing.assert_allclose(cam.to_world[:3, 3], [278, 273, -800])

    # Geometry: every OBJ quad fan-split; light moved by the translate of shapes.xml
    assert scene.num_triangles == 38
    tr = ET.parse(folder / "fragments" / "shapes.xml").getroot().find("shape/transform/translate")
    dy = float(tr.get("y"))
    assert dy == -0.5
    assert np.allclose(light.vertices[:, 1], 548.8 + dy)
    assert {(float(x), float(z)) for x, _, z in light.vertices} == {
        (343, 227), (343, 332), (213, 332), (213, 227)}  # fmt: skip


@pytest.mark.data
def test_variables_override_defaults(cbox_xml):
    s = load_scene(cbox_xml, variables={"spp": 16, "res": 32, "max_depth": 3})
    assert (s.spp, s.camera.width, s.camera.height, s.integrator.max_depth) == (16, 32, 32, 3)
    with pytest.raises(SceneError, match=r"variables \['sp'\] are not used .*max_depth, res, spp"):
        load_scene(cbox_xml, variables={"sp": 16})


@pytest.mark.data
@pytest.mark.mitsuba
def test_cbox_matches_mitsuba_itself(cbox_xml):
    mi = pytest.importorskip("mitsuba", reason="mitsuba not installed (pip install -e '.[peers]')")
    mi.set_variant("scalar_rgb")
    ref = mi.load_file(str(cbox_xml), spp=8, res=64)
    ours = load_scene(cbox_xml, variables={"spp": 8, "res": 64})
    # Mitsuba merges shapes that share a bsdf: compare triangles per material.
    theirs: dict[str, list] = {}
    for s in ref.shapes():
        v = np.array(s.vertex_positions_buffer()).reshape(-1, 3)
        f = np.array(s.faces_buffer()).reshape(-1, 3)
        theirs.setdefault(s.bsdf().id(), []).extend(_canon(v, f))
        if s.emitter() is not None:
            assert s.bsdf().id() == "light"
    mine: dict[str, list] = {}
    for s in ours.shapes:
        mine.setdefault(s.material, []).extend(_canon(s.vertices, s.faces))
    assert {k: sorted(v) for k, v in mine.items()} == {k: sorted(v) for k, v in theirs.items()}
    params = mi.traverse(ref)
    for name, m in ours.materials.items():
        np.testing.assert_allclose(
            m.reflectance, np.array(params[f"{name}.reflectance.value"]), rtol=1e-6
        )
    np.testing.assert_allclose(
        next(s.emission for s in ours.shapes if s.emission),
        np.array(params["area-emitter.radiance.value"]),
        rtol=1e-6,
    )
    sensor = ref.sensors()[0]
    np.testing.assert_allclose(
        ours.camera.to_world, np.array(sensor.world_transform().matrix), atol=1e-5
    )
    assert [ours.camera.width, ours.camera.height] == list(sensor.film().size())
    assert ours.spp == sensor.sampler().sample_count()


# ------------------------------------------------------------------------------ small scenes
SENSOR = """
    <sensor type="perspective">
        <float name="fov" value="45"/>
        <transform name="to_world"><lookat origin="0,0,-5" target="0,0,0" up="0,1,0"/></transform>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="4"/></film>
    </sensor>"""


def write(tmp_path: Path, name: str, body: str) -> Path:
    p = tmp_path / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(textwrap.dedent(body).strip() + "\n")
    return p


def test_subset_features(tmp_path):
    write(tmp_path, "meshes/tri.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    write(
        tmp_path,
        "frag/mats.xml",
        """
        <scene version="3.0.0">
            <default name="albedo" value="0.25"/>
            <bsdf type="twosided" id="two"><bsdf type="diffuse"><rgb name="reflectance" value="$albedo"/></bsdf></bsdf>
            <shape type="obj" id="tri"><string name="filename" value="meshes/tri.obj"/><ref id="two"/></shape>
        </scene>""",
    )
    p = write(
        tmp_path,
        "scene.xml",
        f"""
        <scene version="3.0.0">
            <default name="spp" value="8"/>
            <include filename="frag/mats.xml"/>
            <integrator type="path"><integer name="max_depth" value="4"/><integer name="rr_depth" value="2"/></integrator>
            {SENSOR.replace("</sensor>", '<sampler type="independent"><integer name="sample_count" value="$spp"/></sampler></sensor>')}
            <shape type="rectangle" id="lamp">
                <transform name="to_world">
                    <scale value="2"/>
                    <rotate x="1" angle="90"/>
                    <translate x="1" y="2" z="3"/>
                </transform>
                <emitter type="area"><rgb name="radiance" value="1, 2, 3"/></emitter>
            </shape>
            <shape type="cube">
                <transform name="to_world"><matrix value="1 0 0 5  0 1 0 0  0 0 1 0  0 0 0 1"/></transform>
                <bsdf type="diffuse"><float name="reflectance" value="0.7"/></bsdf>
            </shape>
            <shape type="sphere">
                <point name="center" x="0" y="1" z="0"/><float name="radius" value="0.5"/>
                <boolean name="flip_normals" value="true"/>
                <ref id="glow"/>
            </shape>
            <emitter type="area" id="glow"><float name="radiance" value="4"/></emitter>
            <emitter type="point"><point name="position" value="0, 3, 0"/><rgb name="intensity" value="5"/></emitter>
            <emitter type="point">
                <transform name="to_world"><translate x="1"/></transform>
            </emitter>
        </scene>""",
    )
    s = load_mitsuba_xml(p, variables={"albedo": 0.5})
    names = [x.name for x in s.shapes]
    assert names == ["tri", "lamp", "cube2", "sphere3"]
    tri, lamp, cube, ball = s.shapes
    assert (
        s.materials[tri.material].two_sided and s.materials[tri.material].reflectance == (0.5,) * 3
    )
    # lamp: scale 2, rotate +90 about x (normal +z -> -y), then translate
    assert lamp.emission == (1.0, 2.0, 3.0) and lamp.material == "mitsuba-default"
    n = shp.face_normals(lamp.vertices, lamp.faces)
    assert np.allclose(n / np.linalg.norm(n, axis=1, keepdims=True), [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(lamp.vertices.mean(0), [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(np.ptp(lamp.vertices, axis=0), [4, 0, 4], atol=1e-5)
    np.testing.assert_allclose(cube.vertices.mean(0), [5, 0, 0], atol=1e-6)
    assert s.materials[cube.material].reflectance == (0.7,) * 3
    c = np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(np.linalg.norm(ball.vertices - c, axis=1), 0.5, rtol=1e-6)
    nb = shp.face_normals(ball.vertices, ball.faces)
    assert ((nb * (ball.vertices[ball.faces].mean(1) - c)).sum(1) < 0).all()  # flipped: inward
    assert ball.emission == (4.0, 4.0, 4.0)
    assert [(pl.position, pl.intensity) for pl in s.point_lights] == [
        ((0.0, 3.0, 0.0), (5.0, 5.0, 5.0)),
        ((1.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    ]
    assert (s.integrator.max_depth, s.integrator.rr_depth, s.spp) == (4, 2, 8)
    assert (s.camera.width, s.camera.height, s.camera.fov, s.camera.fov_axis) == (8, 4, 45.0, "x")


def test_mitsuba_defaults(tmp_path, caplog):
    p = write(
        tmp_path,
        "d.xml",
        """
        <scene version="3.0.0">
            <sensor type="perspective"/>
            <shape type="rectangle"><emitter type="area"/></shape>
            <emitter type="area" id="unused"/>
        </scene>""",
    )
    s = load_scene(p)
    assert (
        'd.xml:4: <emitter type="area" id="unused"> is not attached to any shape; ignored'
        in caplog.text
    )
    assert (s.camera.width, s.camera.height, s.spp) == (768, 576, 4)
    assert s.camera.fov == pytest.approx(39.5978, abs=1e-4) and s.camera.fov_axis == "x"
    assert s.shapes[0].emission == (1.0, 1.0, 1.0)
    assert s.materials[s.shapes[0].material].reflectance == (0.5, 0.5, 0.5)


# ------------------------------------------------------------------------------ errors
SHAPE = '<shape type="rectangle"><emitter type="area"/></shape>'


@pytest.mark.parametrize(
    "body, line, expected",
    [
        (
            f'{SENSOR}\n<bsdf type="plastic" id="m"/>\n{SHAPE}',
            7,
            '<bsdf type="plastic" id="m">: unsupported bsdf type \'plastic\'; supported: diffuse, '
            "twosided, conductor, roughconductor, dielectric, roughdielectric",
        ),
        (
            f'{SENSOR}\n<bsdf type="dielectric" id="m"><string name="int_ior" value="glas"/></bsdf>'
            f"\n{SHAPE}",
            7,
            "int_ior 'glas' is not a known material",
        ),
        (
            f'{SENSOR}\n<bsdf type="roughconductor" id="m"><float name="alpha" value="-1"/></bsdf>'
            f"\n{SHAPE}",
            7,
            "roughconductor.alpha is -1.0; expected values in (0.0, 10.0]",
        ),
        (
            f'{SENSOR}\n<texture type="bitmap"/>\n{SHAPE}',
            7,
            '<texture type="bitmap">: unsupported element; supported inside <scene>: <default>, <include>',
        ),
        (
            f'{SENSOR}\n<shape type="disk"/>',
            7,
            "unsupported shape type 'disk'; supported: obj, ply, rectangle",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle">\n<float name="radius" value="1"/>\n</shape>',
            8,
            '<float name="radius">: unsupported property \'radius\' for <shape type="rectangle">; supported: to_world, flip_normals',
        ),
        (
            f'{SENSOR}\n<shape type="rectangle"><ref id="whte"/></shape>\n<bsdf type="diffuse" id="white"/>',
            7,
            "reference to undefined id 'whte'; did you mean 'white'?",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle">\n<bsdf type="diffuse"><spectrum name="reflectance" value="400:0.1"/></bsdf></shape>',
            8,
            '<spectrum name="reflectance">: unsupported element inside <bsdf type="diffuse">',
        ),
        (
            f'{SENSOR}\n<integrator type="path"><integer name="max_depth" value="-1"/></integrator>\n{SHAPE}',
            7,
            "max_depth -1; jaxray needs a finite max_depth >= 1",
        ),
        (
            f'{SENSOR}\n<integrator type="volpath"/>\n{SHAPE}',
            7,
            "unsupported integrator type 'volpath'; supported: path",
        ),
        (
            (
                f'{SENSOR}\n<emitter type="area" id="e"/>\n<shape type="cube"><ref id="e"/></shape>\n'
                '<shape type="rectangle"><ref id="e"/></shape>'
            ),
            7,
            "area emitter is already attached to the shape at line 8; an area emitter can be attached to one shape only",
        ),
        (
            f'{SENSOR}\n<emitter type="envmap"/>\n{SHAPE}',
            7,
            "unsupported emitter type 'envmap'; supported: area, point, spot",
        ),
        (
            f'{SENSOR}\n<shape type="obj"><string name="filename" value="nope.obj"/></shape>',
            7,
            "file 'nope.obj' not found (tried",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle"><float name="x" value="$undefined"/></shape>',
            7,
            "uses undefined variable $undefined",
        ),
        (
            f'{SENSOR}\n<include filename="missing.xml"/>\n{SHAPE}',
            7,
            "file 'missing.xml' not found",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle"><transform name="to_world"><skew/></transform></shape>',
            7,
            "<skew>: unsupported transform element; supported: <translate>",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle"><transform name="to_world">\n<lookat origin="0,0,0" target="0,1,0" up="0,1,0"/></transform></shape>',
            8,
            "parallel",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle"><integer name="flip_normals" value="1"/></shape>',
            7,
            "property 'flip_normals' must be given as <boolean>",
        ),
        (
            f'{SENSOR}\n<shape type="rectangle"><emitter type="area"/></shape>\n<sensor type="thinlens"/>',
            8,
            "only one sensor is supported (first at line 2)",
        ),
        (
            '<sensor type="orthographic"/>',
            1,
            "unsupported sensor type 'orthographic'; supported: perspective",
        ),
        (SENSOR.replace('value="45"', 'value="180"'), 2, "fov 180.0; expected 0 < fov < 180"),
        (
            SENSOR.replace(
                '<film type="hdrfilm">', '<film type="hdrfilm"><rfilter type="gaussian"/>'
            )
            + SHAPE,
            5,
            "unsupported rfilter type 'gaussian'; supported: box",
        ),
        (
            SENSOR.replace('"width" value="8"', '"width" value="0"') + SHAPE,
            5,
            "resolution 0x4; expected positive",
        ),
        (SENSOR.replace('value="45"', 'value="wide"'), 3, "value 'wide' is not a list of numbers"),
    ],
)
def test_errors_name_file_line_element(tmp_path, body, line, expected):
    p = tmp_path / "bad.xml"
    p.write_text('<scene version="3.0.0">' + body + "\n</scene>\n")
    with pytest.raises(SceneError) as info:
        load_scene(p)
    msg = str(info.value)
    assert msg.startswith(f"{p}:{line}: "), msg
    assert expected in msg, msg


def test_malformed_xml_and_cycles(tmp_path):
    p = write(tmp_path, "m.xml", '<scene version="3.0.0">\n<shape type="obj">\n</scene>')
    with pytest.raises(SceneError, match=rf"^{p}:3: malformed XML: mismatched tag"):
        load_scene(p)
    a = write(tmp_path, "a.xml", '<scene><include filename="b.xml"/></scene>')
    write(tmp_path, "b.xml", '<scene><include filename="a.xml"/></scene>')
    with pytest.raises(SceneError, match="include cycle"):
        load_scene(a)
    r = write(tmp_path, "r.xml", "<shape/>")
    with pytest.raises(SceneError, match=r"r\.xml:1: <shape>: the root element must be <scene>"):
        load_scene(r)
    n = write(tmp_path, "n.xml", f"<scene>{SHAPE}</scene>")
    with pytest.raises(SceneError, match=r"n\.xml: no <sensor>"):
        load_scene(n)


def test_mesh_errors_carry_the_xml_location(tmp_path):
    write(tmp_path, "bad.obj", "v 0 0 0\nv 1 0 0\nf 1 2 3\n")
    p = write(
        tmp_path,
        "s.xml",
        f"""
        <scene>{SENSOR}
            <shape type="obj"><string name="filename" value="bad.obj"/></shape>
        </scene>""",
    )
    with pytest.raises(SceneError) as info:
        load_scene(p)
    msg = str(info.value)
    assert msg.startswith(f'{p}:7: <shape type="obj">: '), msg
    assert "bad.obj:3: face index 3 refers to vertex 3, but only 2 vertices" in msg


def test_mutated_scenes_raise_only_scene_error(tmp_path):
    """Deterministic random corruption of attribute values and tag names of a scene using every
    supported feature: the importer either loads it or raises SceneError, never anything else."""
    import random
    import re

    write(tmp_path, "meshes/tri.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    write(
        tmp_path,
        "frag/mats.xml",
        """
        <scene version="3.0.0"><default name="albedo" value="0.25"/>
        <bsdf type="twosided" id="two"><bsdf type="diffuse"><rgb name="reflectance" value="$albedo"/></bsdf></bsdf>
        </scene>""",
    )
    good = textwrap.dedent("""
        <scene version="3.0.0">
        <default name="spp" value="8"/>
        <include filename="frag/mats.xml"/>
        <integrator type="path"><integer name="max_depth" value="4"/><integer name="rr_depth" value="2"/></integrator>
        <sensor type="perspective"><float name="fov" value="45"/><string name="fov_axis" value="smaller"/>
        <transform name="to_world"><lookat origin="0,0,-5" target="0,0,0" up="0,1,0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm"><integer name="width" value="8"/><integer name="height" value="4"/><rfilter type="box"/></film>
        </sensor>
        <shape type="obj" id="tri"><string name="filename" value="meshes/tri.obj"/><ref id="two"/></shape>
        <shape type="rectangle" id="lamp"><transform name="to_world"><scale value="2"/><rotate x="1" angle="90"/>
        <translate x="1" y="2" z="3"/><matrix value="1 0 0 5 0 1 0 0 0 0 1 0 0 0 0 1"/></transform>
        <emitter type="area"><rgb name="radiance" value="1, 2, 3"/></emitter></shape>
        <shape type="sphere"><point name="center" x="0" y="1" z="0"/><float name="radius" value="0.5"/>
        <boolean name="flip_normals" value="true"/><ref id="glow"/></shape>
        <emitter type="area" id="glow"><float name="radiance" value="4"/></emitter>
        <emitter type="point"><point name="position" value="0, 3, 0"/><rgb name="intensity" value="5"/></emitter>
        </scene>""").strip()
    p = tmp_path / "s.xml"
    p.write_text(good)
    assert load_scene(p).num_triangles == 1 + 2 + 1280
    spans = [m.span(1) for m in re.finditer(r'="([^"]*)"', good)]
    spans += [m.span(1) for m in re.finditer(r"<(\w+)", good)]
    junk = ["", "abc", "-1", "0", "1e400", "nan", "$nope", "1,2", "1 2 3 4", "true", "$spp",
            "two", "glow", "bsdf", "shape", "ref", "float", "emitter", "rgb"]  # fmt: skip
    rng = random.Random(0)
    outcomes = {"loaded": 0, "error": 0}
    for _ in range(400):
        a, b = rng.choice(spans)
        p.write_text(good[:a] + rng.choice(junk) + good[b:])
        try:
            load_scene(p)
            outcomes["loaded"] += 1
        except SceneError as e:
            assert str(e).startswith(str(tmp_path)), str(e)
            outcomes["error"] += 1
    assert outcomes["error"] > 200 and outcomes["loaded"] > 10


@pytest.mark.parametrize("typ", ["roughconductor", "roughdielectric"])
def test_sample_visible_is_accepted(tmp_path, typ):
    """Mitsuba's sample_visible only changes how the lobe is sampled (jaxray always samples
    visible normals), so either value imports as the same material as leaving it out."""
    mats = {}
    for flag in (None, "true", "false"):
        prop = "" if flag is None else f'<boolean name="sample_visible" value="{flag}"/>'
        p = write(
            tmp_path,
            f"{typ}-{flag}.xml",
            f"""
            <scene version="3.0.0">
                {SENSOR}
                <shape type="rectangle">
                    <bsdf type="{typ}"><string name="distribution" value="ggx"/>
                        <float name="alpha" value="0.2"/>{prop}</bsdf>
                </shape>
                <emitter type="point"><point name="position" value="0, 3, 0"/></emitter>
            </scene>""",
        )
        s = load_mitsuba_xml(p)
        mats[flag] = s.materials[s.shapes[0].material]
    assert mats["true"] == mats[None] == mats["false"]
    assert dict(mats[None].params)["alpha"] == 0.2
