"""Scene loading: the built-in Cornell box, the YAML format, built-in shapes, transforms, meshes and
the data folder. Tests that need the third-party data folder go through ``jaxray.data`` and skip
with the reason when it is absent."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from jaxray import data as jdata
from jaxray._errors import SceneError
from jaxray.scene import Scene, load_mesh, load_scene
from jaxray.scene import shapes as shp
from jaxray.scene.builtin import cornell_box
from jaxray.scene.description import Camera

REPO = Path(__file__).resolve().parents[1]
CBOX = ("cornell", "mitsuba3_cbox")


# ------------------------------------------------------------------------------ helpers
def canonical_triangles(vertices, faces) -> np.ndarray:
    """Triangles as (F, 9) rows, each rotated so its smallest corner comes first (winding kept), sorted."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (F, 3, 3)
    keys = [tuple(map(tuple, t)) for t in tri]
    out = []
    for t in keys:
        k = min(range(3), key=lambda i: t[i])
        out.append(sum((t[(k + j) % 3] for j in range(3)), ()))
    return np.asarray(sorted(out))


def assert_same_scene(a: Scene, b: Scene, *, atol: float = 0.0) -> None:
    """Same shapes (names, triangles up to order, materials, emission), materials, camera, settings."""
    assert [s.name for s in a.shapes] == [s.name for s in b.shapes]
    for sa, sb in zip(a.shapes, b.shapes):
        ta, tb = (
            canonical_triangles(sa.vertices, sa.faces),
            canonical_triangles(sb.vertices, sb.faces),
        )
        assert ta.shape == tb.shape, sa.name
        np.testing.assert_allclose(ta, tb, atol=atol, rtol=0, err_msg=sa.name)
        assert sa.material == sb.material, sa.name
        assert a.materials[sa.material] == b.materials[sb.material], sa.name
        assert sa.emission == sb.emission, sa.name
    assert a.materials == b.materials
    ca, cb = a.camera, b.camera
    np.testing.assert_allclose(ca.to_world, cb.to_world, atol=1e-12)
    for f in ("type", "fov", "fov_axis", "width", "height", "near_clip", "far_clip", "scale"):
        assert getattr(ca, f) == getattr(cb, f), f
    assert a.point_lights == b.point_lights
    assert a.integrator == b.integrator
    assert (a.spp, a.accel) == (b.spp, b.accel)


# ------------------------------------------------------------------------------ built-in cbox
def test_builtin_cornell_box_needs_no_file(monkeypatch, tmp_path):
    monkeypatch.setenv(jdata.ENV_VAR, str(tmp_path / "no-such-folder"))
    monkeypatch.chdir(tmp_path)
    scene = load_scene("cornell-box")
    assert scene.source == "cornell-box"
    # 6 walls/ceiling quads (the ceiling has 2) + light quad + 2 blocks of 6 quads: 19 quads.
    assert scene.num_triangles == 38
    assert [s.name for s in scene.shapes] == [
        "cbox_luminaire", "cbox_floor", "cbox_ceiling", "cbox_back", "cbox_greenwall",
        "cbox_redwall", "cbox_smallbox", "cbox_largebox",
    ]  # fmt: skip
    assert [len(s.faces) for s in scene.shapes] == [2, 2, 4, 2, 2, 2, 12, 12]


def test_builtin_cornell_box_values():
    scene = cornell_box()
    light = scene.shapes[0]
    # Light rectangle of Cornell's data (y = 548.8, x 213..343, z 227..332), moved by -0.5 in y.
    corners = {tuple(np.round(v.astype(np.float64), 4)) for v in light.vertices}
    assert corners == {(343.0, 548.3, 227.0), (343.0, 548.3, 332.0), (213.0, 548.3, 332.0),
                       (213.0, 548.3, 227.0)}  # fmt: skip
    n = shp.face_normals(light.vertices, light.faces)
    assert (n[:, 1] < 0).all() and np.allclose(n[:, [0, 2]], 0)  # emits downward, into the box
    assert light.emission == (18.387, 10.9873, 2.75357)
    assert all(s.emission is None for s in scene.shapes[1:])
    refl = {k: m.reflectance for k, m in scene.materials.items()}
    assert refl == {
        "box": (0.45, 0.30, 0.90),
        "white": (0.885809, 0.698859, 0.666422),
        "red": (0.570068, 0.0430135, 0.0443706),
        "green": (0.105421, 0.37798, 0.076425),
        "light": (0.936461, 0.740433, 0.705267),
    }
    assert not any(m.two_sided for m in scene.materials.values())
    floor = scene.shapes[1]
    assert {tuple(v) for v in floor.vertices.astype(np.float64).round(4)} == {
        (552.8, 0, 0), (0, 0, 0), (0, 0, 559.2), (549.6, 0, 559.2)}  # fmt: skip
    cam = scene.camera
    np.testing.assert_array_equal(
        cam.to_world, [[1, 0, 0, 278], [0, 1, 0, 273], [0, 0, 1, -800], [0, 0, 0, 1]]
    )
    assert (cam.type, cam.fov, cam.fov_axis, cam.width, cam.height) == (
        "perspective", 39.3077, "smaller", 256, 256)  # fmt: skip
    assert (cam.near_clip, cam.far_clip) == (10.0, 2800.0)
    assert (scene.integrator.type, scene.integrator.max_depth, scene.spp) == ("path", 6, 64)
    # Every wall faces the inside of the box: normals point toward the box centre.
    centre = np.array([278.0, 274.4, 279.6])
    for s in scene.shapes[1:6]:
        v = s.vertices.astype(np.float64)
        nn = shp.face_normals(v, s.faces)
        c = v[s.faces].mean(1)
        facing = ((centre - c) * nn).sum(1) > 0
        if s.name == "cbox_ceiling":  # second quad = the light's hole cover, facing up (outside)
            assert facing.tolist() == [True, True, False, False]
        else:
            assert facing.all(), s.name


@pytest.mark.data
def test_builtin_equals_mitsuba_xml_import():
    xml = jdata.require_data(*CBOX, "cbox-rgb.xml")
    imported = load_scene(xml, variables={"spp": 64})
    assert imported.source == str(xml)
    assert_same_scene(cornell_box(), imported)


def test_yaml_cornell_box_equals_builtin():
    scene = load_scene(REPO / "configs" / "scenes" / "cornell-box.yaml")
    assert_same_scene(cornell_box(), scene)
    # bit-identical geometry (same float64 arithmetic, same float32 rounding)
    for a, b in zip(cornell_box().shapes, scene.shapes):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)


@pytest.mark.data
def test_bunny_in_box():
    jdata.require_data("stanford", "bunny_bun_zipper.ply")
    jdata.require_data(*CBOX, "meshes", "cbox_floor.obj")
    scene = load_scene("bunny-in-box")  # found in configs/scenes/
    bunny = next(s for s in scene.shapes if s.name == "bunny")
    assert len(bunny.faces) == 69_451
    assert scene.num_triangles == 69_451 + 2 + 2 + 4 + 2 + 2 + 2
    lo, hi = bunny.vertices.min(0), bunny.vertices.max(0)
    assert abs(lo[1]) < 0.1  # stands on the floor (y = 0)
    assert (lo > [0, -0.1, 0]).all() and (hi < [549.6, 548.3, 559.2]).all()  # inside the box
    assert scene.materials["bunny"].two_sided


# ------------------------------------------------------------------------------ built-in shapes
def test_rectangle_is_mitsubas():
    v, f = shp.rectangle()
    assert v.shape == (4, 3) and f.shape == (2, 3)
    np.testing.assert_array_equal(np.abs(v[:, :2]), 1)
    np.testing.assert_array_equal(v[:, 2], 0)
    n = shp.face_normals(v, f)
    np.testing.assert_allclose(n / np.linalg.norm(n, axis=1, keepdims=True), [[0, 0, 1]] * 2)
    assert np.linalg.norm(n, axis=1).sum() / 2 == pytest.approx(4.0)  # area of [-1, 1]^2


def test_cube_outward_and_closed():
    v, f = shp.cube()
    assert v.shape == (24, 3) and f.shape == (12, 3)
    np.testing.assert_array_equal(np.abs(v), 1)
    n = shp.face_normals(v, f)
    c = v[f].mean(1)
    assert ((n * c).sum(1) > 0).all()  # outward
    assert np.linalg.norm(n, axis=1).sum() / 2 == pytest.approx(24.0)
    # closed once corners are merged: every edge used twice in opposite directions
    key = {tuple(p): i for i, p in enumerate(np.unique(v, axis=0))}
    ff = np.array([[key[tuple(v[i])] for i in t] for t in f])
    edges = {(a, b) for t in ff for a, b in zip(t, np.roll(t, -1))}
    assert len(edges) == 36 and all((b, a) in edges for a, b in edges)


@pytest.mark.parametrize("subdivisions", [0, 1, 3])
def test_sphere_tessellation(subdivisions):
    c, r = np.array([1.0, -2.0, 3.0]), 2.5
    v, f = shp.sphere(c, r, subdivisions)
    assert len(f) == 20 * 4**subdivisions
    np.testing.assert_allclose(np.linalg.norm(v - c, axis=1), r, rtol=1e-6)
    n = shp.face_normals(v, f)
    assert ((n * (v[f].mean(1) - c)).sum(1) > 0).all()  # outward
    area = np.linalg.norm(n, axis=1).sum() / 2
    assert area < 4 * np.pi * r**2 and (subdivisions < 3 or area > 0.99 * 4 * np.pi * r**2)


# ------------------------------------------------------------------------------ transforms
def test_transform_order_and_ops():
    p = np.array([[1.0, 0.0, 0.0]])
    m = shp.compose([shp.translate([1, 0, 0]), shp.scale(2)])  # translate first, then scale
    np.testing.assert_allclose(shp.transform_points(m, p), [[4, 0, 0]])
    np.testing.assert_allclose(
        shp.transform_points(shp.rotate([0, 0, 1], 90), p), [[0, 1, 0]], atol=1e-7
    )
    # Mitsuba look_at: +z toward the target, +y up, +x = up x dir (the image's left)
    m = shp.lookat([0, 0, 0], [0, 0, 1], [0, 1, 0])
    np.testing.assert_array_equal(m, np.eye(4))
    m = shp.lookat([1, 2, 3], [1, 2, 2], [0, 1, 0])  # looking along -z: left is -x
    np.testing.assert_allclose(m[:3, :3], np.diag([-1, 1, -1]), atol=1e-12)
    np.testing.assert_array_equal(m[:3, 3], [1, 2, 3])
    with pytest.raises(SceneError, match="parallel"):
        shp.lookat([0, 0, 0], [0, 1, 0], [0, 1, 0])


def _base(**shape) -> dict:
    return {
        "camera": {"origin": [0, 0, -5], "target": [0, 0, 0], "width": 8, "height": 8},
        "materials": {"white": {"reflectance": 0.5}},
        "shapes": [{"type": "rectangle", "material": "white", **shape}],
        "lights": [{"type": "point", "position": [0, 0, -1], "intensity": [2, 2, 2]}],
    }


def test_yaml_transform_list_composes_in_order():
    d = _base(
        to_world=[
            {"scale": [2, 1, 1]},
            {"rotate": {"axis": [0, 0, 1], "angle": 90}},
            {"translate": [0, 0, 5]},
        ]
    )
    v = load_scene(d).shapes[0].vertices
    # corner (1, 1, 0) -> scale (2, 1, 0) -> rotate z 90 (-1, 2, 0) -> translate (-1, 2, 5)
    assert any(np.allclose(p, [-1, 2, 5], atol=1e-6) for p in v)
    m = [[1, 0, 0, 3], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
    v2 = load_scene(_base(to_world=[{"matrix": m}])).shapes[0].vertices
    np.testing.assert_allclose(v2, shp.rectangle()[0] + [3, 0, 0])
    v3 = load_scene(_base(to_world=[{"matrix": [x for row in m for x in row]}])).shapes[0].vertices
    np.testing.assert_array_equal(v2, v3)
    la = load_scene(_base(to_world=[{"lookat": {"origin": [0, 0, 0], "target": [0, 0, -1]}}]))
    n = shp.face_normals(la.shapes[0].vertices, la.shapes[0].faces)
    assert (n[:, 2] < 0).all()  # the rectangle's +z front now faces -z


def test_yaml_features(tmp_path):
    d = _base(emitter={"radiance": 3.0}, flip_normals=True, name="lamp")
    d["shapes"].append(
        {
            "type": "sphere",
            "center": [0, 0, 2],
            "radius": 0.5,
            "subdivisions": 2,
            "material": {"type": "diffuse", "reflectance": [0.1, 0.2, 0.3], "two_sided": True},
        }
    )
    d["shapes"].append({"type": "cube", "material": "white", "to_world": [{"scale": 0.1}]})
    d["camera"] = {
        "type": "orthographic",
        "origin": [0, 0, -5],
        "target": [0, 0, 0],
        "up": [0, 1, 0],
        "scale": 2.5,
        "width": 4,
        "height": 2,
    }
    d["integrator"] = {"max_depth": 3, "rr_depth": 2, "spp_per_pass": 8}
    d["spp"], d["accel"] = 16, "brute"
    s = load_scene(d)
    lamp, ball, box = s.shapes
    assert lamp.name == "lamp" and lamp.emission == (3.0, 3.0, 3.0)
    assert (shp.face_normals(lamp.vertices, lamp.faces)[:, 2] < 0).all()  # flipped
    assert len(ball.faces) == 320 and s.materials[ball.material].two_sided
    assert s.materials[ball.material].reflectance == (0.1, 0.2, 0.3)
    assert box.name == "cube2" and np.abs(box.vertices).max() == pytest.approx(0.1)
    assert s.point_lights[0].intensity == (2.0, 2.0, 2.0)
    assert (s.camera.type, s.camera.scale, s.camera.width, s.camera.height) == (
        "orthographic",
        2.5,
        4,
        2,
    )
    assert (s.integrator.max_depth, s.integrator.rr_depth, s.integrator.spp_per_pass) == (3, 2, 8)
    assert (s.spp, s.accel) == (16, "brute")
    cam = load_scene(_base()).camera
    assert (cam.fov, cam.fov_axis) == (Camera.fov, Camera.fov_axis)  # documented defaults


def test_mesh_paths_relative_and_data_prefix(tmp_path, monkeypatch):
    (tmp_path / "scene" / "meshes").mkdir(parents=True)
    (tmp_path / "scene" / "meshes" / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    (tmp_path / "data" / "sub").mkdir(parents=True)
    (tmp_path / "data" / "sub" / "quad.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n"
    )
    yml = tmp_path / "scene" / "s.yaml"
    yml.write_text(
        "camera: {origin: [0, 0, -5], target: [0, 0, 0]}\n"
        "materials: {white: {reflectance: 0.5}}\n"
        "shapes:\n"
        "  - {type: mesh, file: meshes/tri.obj, material: white, emitter: {radiance: 1}}\n"
        "  - {type: mesh, file: 'data:sub/quad.obj', material: white}\n"
    )
    monkeypatch.chdir(tmp_path)  # relative paths must not depend on the working directory
    s = load_scene(yml, data_dir=tmp_path / "data")
    assert [x.name for x in s.shapes] == ["tri", "quad"]
    assert s.num_triangles == 3
    monkeypatch.setenv(jdata.ENV_VAR, str(tmp_path / "data"))
    assert load_scene(yml).num_triangles == 3
    monkeypatch.setenv(jdata.ENV_VAR, str(tmp_path / "missing"))
    with pytest.raises(SceneError, match=r"s\.yaml:5: shapes\[1\]\.file: data folder .*missing"):
        load_scene(yml)


def test_scene_name_lookup_in_configs(tmp_path, monkeypatch):
    from jaxray.scene import loading

    (tmp_path / "tiny.yaml").write_text(
        "camera: {origin: [0, 0, -5], target: [0, 0, 0]}\n"
        "materials: {white: {reflectance: 0.5}}\n"
        "shapes: [{type: rectangle, material: white, emitter: {radiance: 1}}]\n"
    )
    monkeypatch.setattr(loading, "CONFIG_SCENES", tmp_path)
    assert load_scene("tiny").source == str(tmp_path / "tiny.yaml")
    with pytest.raises(SceneError, match="did you mean 'tiny'"):
        load_scene("tinny")


# ------------------------------------------------------------------------------ meshes
def test_obj_fans_negative_indices_and_nothing_merged(tmp_path):
    p = tmp_path / "poly.obj"
    p.write_text(
        "# pentagon + a triangle with relative indices; one unused vertex; duplicate positions\n"
        "v 0 0 0\nv 1 0 0\nv 2 1 0\nv 1 2 0\nv 0 1 0\nv 9 9 9\n"
        "vn 0 0 1\nvt 0 0\n"
        "f 1/1/1 2/1/1 3/1/1 4//1 5\n"
        "v 0 0 0\nv 1 0 0\nv 0 1 0\n"
        "f -3 -2 -1\n"
    )
    m = load_mesh(p)
    assert m.vertices.shape == (9, 3) and m.vertices.dtype == np.float32
    np.testing.assert_array_equal(m.faces, [[0, 1, 2], [0, 2, 3], [0, 3, 4], [6, 7, 8]])
    assert m.faces.dtype == np.int32


@pytest.mark.data
def test_obj_matches_trimesh_on_cbox_meshes():
    trimesh = pytest.importorskip("trimesh")
    folder = jdata.require_data(*CBOX, "meshes")
    for f in sorted(folder.glob("*.obj")):
        ours = load_mesh(f)
        ref = trimesh.load(f, process=False, force="mesh")
        np.testing.assert_array_equal(
            canonical_triangles(ours.vertices, ours.faces),
            canonical_triangles(np.asarray(ref.vertices, np.float32), ref.faces),
            err_msg=f.name,
        )


def test_ply_through_trimesh(tmp_path):
    p = tmp_path / "t.ply"
    p.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nelement face 1\nproperty list uchar int vertex_indices\n"
        "end_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    )
    m = load_mesh(p)
    np.testing.assert_array_equal(m.faces, [[0, 1, 2]])
    np.testing.assert_array_equal(m.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])


def test_degenerate_faces_kept_by_default_removed_by_repair(tmp_path, caplog):
    p = tmp_path / "deg.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 2 0 0\nf 1 2 3\nf 1 2 4\nf 1 1 3\n")
    assert len(load_mesh(p).faces) == 3
    with caplog.at_level(logging.INFO, logger="jaxray.scene"):
        m = load_mesh(p, repair=True)
    assert m.removed_degenerate == 2 and len(m.faces) == 1
    assert "removed 2 degenerate" in caplog.text
    d = _base()
    d["shapes"].append({"type": "mesh", "file": str(p), "material": "white", "repair": True})
    assert load_scene(d).shapes[1].faces.shape == (1, 3)


def test_data_dir_resolution(monkeypatch, tmp_path):
    monkeypatch.setenv(jdata.ENV_VAR, str(tmp_path))
    assert jdata.data_dir() == tmp_path
    assert jdata.data_path("a", "b.ply") == tmp_path / "a" / "b.ply"
    assert not jdata.has_data("a")
    monkeypatch.delenv(jdata.ENV_VAR)
    default = REPO.parent / "shared" / "data"
    if default.is_dir():
        assert jdata.data_dir() == default
    monkeypatch.setattr(jdata, "data_dir", lambda: None)
    assert jdata.data_path("x") == jdata.DEFAULT_DATA_DIR / "x"  # unchecked: callers test .exists()
    with pytest.raises(SceneError, match="no data folder: set \\$JAXRAY_DATA"):
        jdata.data_root()
    with pytest.raises(SceneError, match="from data_dir="):
        jdata.data_root(tmp_path / "nope")


@pytest.mark.data
def test_docs_example_loads(tmp_path):
    jdata.require_data("stanford", "bunny_bun_zipper.ply")
    text = (REPO / "docs" / "scene-format.md").read_text()
    example = text.split("```yaml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "floor.obj").write_text(
        "v -5 0 -5\nv -5 0 5\nv 5 0 5\nv 5 0 -5\nf 1 2 3 4\n"
    )
    (tmp_path / "example.yaml").write_text(example)
    s = load_scene(tmp_path / "example.yaml")
    assert [x.name for x in s.shapes] == ["lamp", "sphere1", "bunny_bun_zipper", "floor"]
    lamp = s.shapes[0]
    assert (shp.face_normals(lamp.vertices, lamp.faces)[:, 1] < 0).all()  # faces down, as commented
    assert s.materials["paper"].two_sided and len(s.point_lights) == 1


def test_yaml_anchors_and_merge_keys(tmp_path):
    p = tmp_path / "merge.yaml"
    p.write_text(
        "camera: {origin: [0, 0, -5], target: [0, 0, 0]}\n"
        "materials:\n"
        "  white: &w {type: diffuse, reflectance: 0.5}\n"
        "  grey: {<<: *w, reflectance: 0.25}\n"  # an explicit key overrides a merged one
        "shapes:\n"
        "  - &lamp {type: rectangle, material: white, emitter: {radiance: 1}}\n"
        "  - {<<: *lamp, name: second, material: grey}\n"
    )
    s = load_scene(p)
    assert s.materials["grey"].reflectance == (0.25,) * 3
    assert [(x.name, x.material, x.emission) for x in s.shapes] == [
        ("rectangle0", "white", (1.0, 1.0, 1.0)),
        ("second", "grey", (1.0, 1.0, 1.0)),
    ]


def test_rotation_about_a_tiny_axis():
    """The axis's direction is what counts: a tiny axis (its norm underflows in float64) rotates
    like the unit one; only an all-zero or non-finite axis is refused."""
    np.testing.assert_array_equal(
        shp.rotate([0.0, 8.8e-296, 0.0], 90.0), shp.rotate([0, 1, 0], 90.0)
    )
    np.testing.assert_allclose(
        shp.rotate([0, 1, 0], 90.0)[:3, :3] @ [1, 0, 0], [0, 0, -1], atol=1e-15
    )
    for bad in ([0.0, 0.0, 0.0], [np.nan, 1.0, 0.0], [np.inf, 0.0, 0.0]):
        with pytest.raises(SceneError, match="rotation axis"):
            shp.rotate(bad, 10.0)
