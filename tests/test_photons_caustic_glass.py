"""The YAML description of pbrt-v3's caustic-glass scene (configs/scenes/caustic-glass.yaml)
matches the pbrt file where it claims to: the camera is the one jaxray's pbrt importer makes from
the file's LookAt/fov/resolution, the glass is the file's mesh with its index, and the area light
that replaces the spot sits at the spot's position, faces its target and has its intensity."""

import numpy as np

from jaxray import data as jdata
from jaxray.scene.loading import load_scene
from jaxray.scene.pbrt import load_pbrt

FOLDER = ("caustics", "pbrt-v3_caustic-glass")


def test_caustic_glass_yaml_matches_the_pbrt_file(tmp_path):
    jdata.require_data(*FOLDER, "f16-9a.pbrt")
    scene = load_scene("configs/scenes/caustic-glass.yaml")
    # The file's camera through the pbrt-v4 importer (same LookAt, fov, 700x1000 aspect).
    (tmp_path / "cam.pbrt").write_text(
        "LookAt -5.5 7 -5.5  -4.75 2.25 0  0 1 0\n"
        'Camera "perspective" "float fov" [30]\n'
        'Film "rgb" "integer xresolution" [70] "integer yresolution" [100]\n'
        "WorldBegin\n"
        'LightSource "point" "point3 from" [0 5 9]\n'
        'Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2]\n'
    )
    cam = load_pbrt(tmp_path / "cam.pbrt").camera
    np.testing.assert_allclose(scene.camera.to_world, cam.to_world, atol=1e-6)
    assert (scene.camera.width, scene.camera.height) == (cam.width, cam.height)

    # pbrt's fov is along the shorter axis (x here): compare the image plane's half width.
    def half_width(c):
        t = np.tan(np.radians(c.fov) / 2)
        axis = c.fov_axis
        if axis == "smaller":
            axis = "x" if c.width <= c.height else "y"
        assert axis in ("x", "y")
        return t if axis == "x" else t * c.width / c.height

    np.testing.assert_allclose(half_width(scene.camera), half_width(cam), rtol=1e-6)
    np.testing.assert_allclose(half_width(scene.camera), np.tan(np.radians(15)), rtol=1e-6)
    shapes = {s.name: s for s in scene.shapes}
    assert len(shapes["glass"].faces) == 88064
    glass = scene.materials[shapes["glass"].material]
    assert glass.type == "dielectric" and dict(glass.params)["int_ior"] == 1.25
    lamp = shapes["lamp"]
    v = np.asarray(lamp.vertices, np.float64)
    centre = v.mean(0)
    np.testing.assert_allclose(centre, [0, 5, 9], atol=1e-5)
    n = np.cross(v[1] - v[0], v[2] - v[0])
    area = 0.5 * np.linalg.norm(n) * 2  # two triangles of the quad
    n = n / np.linalg.norm(n)
    to_target = np.array([-5, 2.75, 0]) - centre
    np.testing.assert_allclose(n, to_target / np.linalg.norm(to_target), atol=1e-5)
    # On-axis intensity L A equals the spot's scale (blackbody I [5500 125]: 125 W/sr).
    np.testing.assert_allclose(np.asarray(lamp.emission) * area, 125.0, rtol=1e-5)
