"""Spot lights (``jaxray.emitters.point``): the falloff curves and their power against the peers'
formulas (independent numpy oracles, numerical quadrature), emitted photon power, irradiance on a
plane under a spot light against the analytic value (photons and the path tracer's next-event
estimation), the YAML format's errors, and a Mitsuba 3 cross-check of a spot-lit diffuse scene."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

import jaxray
from jaxray._errors import SceneError
from jaxray.emitters.point import FALLOFFS, cone_factor, falloff
from jaxray.photons.tracing import emit_photons, trace_photons
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import Camera, Material, PointLight, Scene, Shape
from jaxray.scene.yaml_format import parse_scene_dict

BEAM, CUTOFF = 20.0, 40.0


def load_yaml_string(text: str, source: str) -> Scene:
    return parse_scene_dict(yaml.safe_load(text), source=source)


def _oracle(theta, beam, cutoff, kind):
    """The peers' curves, written from their definitions (radians)."""
    cos, ca, cb = np.cos(theta), np.cos(beam), np.cos(cutoff)
    if kind == "linear":  # Mitsuba 3 spot.cpp: (cutoff - acos(cos)) / (cutoff - beam)
        t = (cutoff - theta) / (cutoff - beam)
    elif kind == "pbrt-v3":  # pbrt-v3 SpotLight::Falloff
        t = ((cos - cb) / (ca - cb)) ** 4
    else:  # pbrt-v4 SmoothStep(cosFalloffEnd, cosFalloffStart, cos)
        x = np.clip((cos - cb) / (ca - cb), 0, 1)
        t = x * x * (3 - 2 * x)
    return np.where(theta <= beam, 1.0, np.where(theta < cutoff, t, 0.0))


@pytest.mark.parametrize("kind", FALLOFFS)
def test_falloff_and_power_match_the_peers_formulas(kind):
    a, b = math.radians(BEAM), math.radians(CUTOFF)
    theta = np.linspace(0.0, math.pi, 20001)
    ours = np.asarray(
        jax.vmap(
            lambda c: falloff(c, jnp.float32(a), jnp.float32(b), jnp.int32(FALLOFFS.index(kind)))
        )(jnp.asarray(np.cos(theta), jnp.float32))
    )
    want = _oracle(theta, a, b, kind)
    np.testing.assert_allclose(ours, want, atol=2e-4)
    # int f d omega / (2 pi) = int f(theta) sin(theta) d theta (trapezoid, fine grid)
    g = want * np.sin(theta)
    quad = float(np.sum(0.5 * (g[1:] + g[:-1]) * np.diff(theta)))
    np.testing.assert_allclose(cone_factor(a, b, kind), quad, rtol=1e-6)
    # a point light is the whole sphere
    assert cone_factor(math.pi, math.pi, kind) == pytest.approx(2.0)


def _quad(name, z, half, material):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return Shape(name, v.astype(np.float32), np.array([[0, 1, 2], [0, 2, 3]], np.int32), material)


H, I0 = 1.0, 5.0


def _spot(kind="linear", direction=(0.0, 0.0, -1.0)):
    return PointLight((0.0, 0.0, H), (I0,) * 3, direction, CUTOFF, BEAM, kind)


def _plane_scene(kind, camera=None):
    return Scene(
        shapes=(_quad("floor", 0.0, 1.0, "m"),),
        materials={"m": Material(reflectance=(0.6,) * 3)},
        camera=camera or Camera(width=4, height=4),
        point_lights=(_spot(kind),),
        accel="brute",
    ).validate()


def _irradiance(r, kind):
    """Analytic irradiance on the plane at distance ``r`` from the spot's foot."""
    d = np.sqrt(r * r + H * H)
    return I0 * _oracle(np.arccos(H / d), math.radians(BEAM), math.radians(CUTOFF), kind) * H / d**3


@pytest.mark.parametrize("kind", FALLOFFS)
def test_emitted_photon_power_is_the_spot_lights_power(kind):
    arr, _ = scene_arrays(_plane_scene(kind))
    n = 1 << 15
    _, d, power = jax.jit(emit_photons, static_argnames="num_photons")(
        arr, key=jax.random.key(0), num_photons=n
    )
    d, power = np.asarray(d, np.float64), np.asarray(power, np.float64)
    want = I0 * 2 * np.pi * cone_factor(math.radians(BEAM), math.radians(CUTOFF), kind)
    sigma = power[:, 0].std() * np.sqrt(n)
    assert abs(power[:, 0].sum() - want) < 4 * sigma, (power[:, 0].sum(), want, sigma)
    assert sigma < 0.03 * want
    # every photon leaves inside the cutoff cone, and those inside the beam carry the peak power
    cos = -d[:, 2]
    assert cos.min() >= math.cos(math.radians(CUTOFF)) - 1e-6
    inner = cos > math.cos(math.radians(BEAM))
    solid = 2 * np.pi * (1 - math.cos(math.radians(CUTOFF)))
    np.testing.assert_allclose(power[inner, 0], I0 * solid / n, rtol=1e-5)


def test_photon_irradiance_under_a_spot_light_matches_analytic():
    kind = "pbrt-v3"
    arr, _ = scene_arrays(_plane_scene(kind))
    n = 1 << 17
    ph = jax.jit(trace_photons, static_argnames=("num_photons", "max_depth"))(
        arr, key=jax.random.key(3), num_photons=n, max_depth=1
    )
    valid = np.asarray(ph.valid)
    p = np.asarray(ph.position, np.float64)[valid] + np.asarray(arr.origin, np.float64)
    power = np.asarray(ph.power, np.float64)[valid, 0]
    r = np.hypot(p[:, 0], p[:, 1])
    edges = np.linspace(0.0, H * math.tan(math.radians(CUTOFF)) * 1.02, 13)
    flux, _ = np.histogram(r, edges, weights=power)
    count, _ = np.histogram(r, edges)
    fine = np.linspace(0.0, edges[-1], 200001)
    e = _irradiance(fine, kind) * 2 * np.pi * fine
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (e[1:] + e[:-1]) * np.diff(fine))])
    want = np.diff(np.interp(edges, fine, cum))
    lit = want > 0.01 * want.max()
    rel = flux[lit] / want[lit] - 1.0
    # Poisson noise of each annulus' count (weights vary by < 1/0.9 inside the beam) ...
    assert np.all(np.abs(rel) < 4.0 / np.sqrt(count[lit]) + 1e-3), (rel, count[lit])
    # ... and nothing lands outside the cutoff cone
    assert r.max() <= H * math.tan(math.radians(CUTOFF)) * (1 + 1e-5)


def _top_camera(res=24, half=1.0):
    look = jaxray.scene.shapes.lookat((0.0, 0.0, 3.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    return Camera(type="orthographic", to_world=look, scale=half, width=res, height=res)


@pytest.fixture(scope="module")
def spot_pixels():
    """The plane under the spot seen from above, and its analytic pixel means: direct light
    only, radiance rho / pi * E, averaged over an 8 x 8 grid of points in each pixel."""
    kind, res, half = "linear", 24, 1.0
    scene = _plane_scene(kind, _top_camera(res, half))
    s = (np.arange(res * 8) + 0.5) / (res * 8) * 2 * half - half  # pixel sub-grid, world units
    x, y = np.meshgrid(s, s)
    want = 0.6 / np.pi * _irradiance(np.hypot(x, y), kind).reshape(res, 8, res, 8).mean((1, 3))
    assert want.max() > 0 and (want == 0).any()  # the cutoff lies inside the view
    return scene, want


@pytest.mark.parametrize(
    ("integrator", "params", "tol"),
    [
        ("path", (), 0.03),  # next-event estimation: exact up to the pixel jitter
        ("whitted", (), 0.03),
        ("raycast", (("mode", "flat"),), 0.03),
        # radiosity: each of the plane's two triangles in 16^2 patches (0.125 wide) of constant
        # mean irradiance, shown Gouraud-interpolated
        pytest.param("radiosity", (("subdivisions", 16),), 0.25, marks=pytest.mark.slow),
    ],
)
def test_direct_light_under_a_spot_light_matches_analytic(spot_pixels, integrator, params, tol):
    scene, want = spot_pixels
    scene = scene.replace(
        integrator=jaxray.scene.description.IntegratorSettings(
            type=integrator, max_depth=2, spp_per_pass=16, params=params
        )
    )
    img = jaxray.render(scene, spp=64, seed=0).image[..., 0]
    err = np.abs(img - want)
    assert err.max() < tol * want.max(), err.max() / want.max()
    np.testing.assert_allclose(img.sum(), want.sum(), rtol=tol / 10)


@pytest.mark.parametrize(
    ("light", "message"),
    [
        ("{type: spot, position: [0, 0, 1], target: [0, 0, 1], intensity: 1}", "zero direction"),
        ("{type: spot, position: [0, 0, 1], direction: [0, 0, 0], intensity: 1}", "zero direction"),
        (
            "{type: spot, position: [0, 0, 1], direction: [0, 0, -1], intensity: 1, cutoff_angle: 10,"
            " beam_width: 20}",
            "beam_width <= cutoff_angle",
        ),
        ("{type: spot, position: [0, 0, 1], intensity: 1}", "exactly one of 'target'"),
        (
            "{type: spot, position: [0, 0, 1], direction: [0, 0, -1], intensity: 1, cutoff_angle: 0}",
            "cutoff_angle",
        ),
        (
            "{type: spot, position: [0, 0, 1], direction: [0, 0, -1], intensity: 1, falloff: cubic}",
            "falloff",
        ),
    ],
)
def test_bad_spot_lights_raise_scene_errors(light, message):
    text = f"""
camera: {{width: 4, height: 4}}
materials: {{m: {{type: diffuse}}}}
shapes: [{{type: rectangle, material: m}}]
lights: [{light}]
"""
    with pytest.raises(SceneError, match=message) as e:
        load_yaml_string(text, source="bad.yaml")
    assert "bad.yaml" in str(e.value) and "lights" in str(e.value)


def test_description_rejects_bad_cones():
    for kwargs, message in (
        ({"direction": (0.0, 0.0, 0.0)}, "direction"),
        ({"cutoff_angle": 10.0, "beam_width": 20.0}, "beam_width"),
        ({"falloff": "cubic"}, "falloff"),
    ):
        light = PointLight(
            (0.0, 0.0, 1.0), (1.0,) * 3, **{"cutoff_angle": 30.0, "beam_width": 20.0, **kwargs}
        )
        with pytest.raises(SceneError, match=message):
            _plane_scene("linear").replace(point_lights=(light,)).validate()


SPOT_SCENE = """
spp: 64
accel: bvh
integrator: {type: path, max_depth: 3, spp_per_pass: 64}
camera:
  type: perspective
  to_world: [{lookat: {origin: [0, -3, 3], target: [0, 0, 0.3], up: [0, 0, 1]}}]
  fov: 45
  width: 24
  height: 24
materials:
  floor: {type: diffuse, reflectance: [0.7, 0.6, 0.5]}
  box: {type: diffuse, reflectance: [0.3, 0.5, 0.8]}
shapes:
  - {name: floor, type: rectangle, material: floor, to_world: [{scale: 3}]}
  - {name: box, type: cube, material: box, to_world: [{scale: 0.3}, {translate: [0.2, 0.1, 0.3]}]}
lights:
  - {type: spot, position: [-0.5, -0.8, 2.0], target: [0, 0, 0], intensity: [8, 8, 6],
     cutoff_angle: 35, beam_width: 20}
"""


@pytest.mark.mitsuba
def test_path_tracer_matches_mitsuba_on_a_spot_lit_scene():
    mi = pytest.importorskip("mitsuba", reason="mitsuba not installed (pip install -e '.[peers]')")
    from jaxray.interop import to_mitsuba

    mi.set_variant("scalar_rgb")
    scene = load_yaml_string(SPOT_SCENE, source="spot.yaml")
    d, unsupported = to_mitsuba(scene)
    assert unsupported == []
    assert [v["type"] for v in d.values() if isinstance(v, dict) and "cutoff_angle" in v] == [
        "spot"
    ]
    theirs = np.asarray(mi.render(mi.load_dict(d), spp=256, seed=1))[..., :3]
    ours = jaxray.render(scene, spp=256, seed=0).image
    assert theirs.max() > 0.1
    # Same expectation: the mean images agree per channel to 1%, and 16-pixel blocks (the
    # cone's edge, the box's shadow) within 5% of the brightest block.
    np.testing.assert_allclose(ours.mean((0, 1)), theirs.mean((0, 1)), rtol=0.01)
    block = lambda im: im.reshape(6, 4, 6, 4, 3).mean((1, 3))
    assert np.abs(block(ours) - block(theirs)).max() < 0.05 * block(theirs).max()


def test_pbrt_spot_light_import(tmp_path):
    from jaxray.scene.pbrt import load_pbrt

    (tmp_path / "spot.pbrt").write_text(
        "WorldBegin\n"
        "Translate 0 1 0\n"
        'LightSource "spot" "rgb I" [1 2 3] "float scale" 2 "point3 from" [0 5 9]\n'
        '  "point3 to" [-5 2.75 0] "float coneangle" 40 "float conedelta" 15\n'
        'LightSource "spot" "rgb I" [1 1 1]\n'
        'Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2]\n'
    )
    a, b = load_pbrt(tmp_path / "spot.pbrt").point_lights
    assert a.position == (0.0, 6.0, 9.0) and a.intensity == (2.0, 4.0, 6.0)
    np.testing.assert_allclose(a.direction, [-5, -2.25, -9])
    assert (a.cutoff_angle, a.beam_width, a.falloff) == (40.0, 25.0, "smoothstep")
    # pbrt's defaults: from the origin along +z, coneangle 30, conedelta 5
    assert b.position == (0.0, 1.0, 0.0) and b.direction == (0.0, 0.0, 1.0)
    assert (b.cutoff_angle, b.beam_width) == (30.0, 25.0)


@pytest.mark.data
def test_caustic_glass_spot_yaml_has_the_pbrt_files_spot(tmp_path):
    from jaxray import data as jdata
    from jaxray.scene.pbrt import load_pbrt

    pbrt = jdata.require_data("caustics", "pbrt-v3_caustic-glass", "f16-9a.pbrt").read_text()
    line = next(x for x in pbrt.splitlines() if x.startswith('LightSource "spot"'))
    assert '"point from" [0 5 9]' in line and "[5500 125]" in pbrt
    (tmp_path / "s.pbrt").write_text(
        'WorldBegin\nLightSource "spot" "point3 from" [0 5 9] "point3 to" [-5 2.75 0]\n'
        'Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2]\n'
    )
    (want,) = load_pbrt(tmp_path / "s.pbrt").point_lights
    (light,) = jaxray.load_scene("configs/scenes/caustic-glass-spot.yaml").point_lights
    assert light.position == want.position
    np.testing.assert_allclose(light.direction, want.direction)
    # pbrt-v3's cone defaults (coneangle 30, conedelta 5); Mitsuba's falloff curve, so that the
    # equal-time study's Mitsuba renders the same scene
    assert (light.cutoff_angle, light.beam_width, light.falloff) == (30.0, 25.0, "linear")
    from jaxray.interop import to_mitsuba

    pytest.importorskip("mitsuba", reason="mitsuba not installed")
    scene = jaxray.load_scene("configs/scenes/caustic-glass-spot.yaml")
    _, unsupported = to_mitsuba(scene.replace(integrator=jaxray.scene.IntegratorSettings()))
    assert unsupported == []


def test_mitsuba_xml_spot_light_import(tmp_path):
    from jaxray.scene.mitsuba_xml import load_mitsuba_xml

    (tmp_path / "s.xml").write_text(
        """<scene version="3.0.0">
  <sensor type="perspective"><film type="hdrfilm"><integer name="width" value="4"/>
    <integer name="height" value="4"/></film></sensor>
  <shape type="rectangle"><bsdf type="diffuse"/></shape>
  <emitter type="spot">
    <transform name="to_world"><lookat origin="1, 2, 3" target="1, 2, 0" up="0, 1, 0"/></transform>
    <rgb name="intensity" value="4, 5, 6"/>
    <float name="cutoff_angle" value="30"/>
  </emitter>
  <emitter type="spot"><float name="cutoff_angle" value="10"/>
    <float name="beam_width" value="15"/></emitter>
</scene>"""
    )
    with pytest.raises(SceneError, match="beam_width"):
        load_mitsuba_xml(tmp_path / "s.xml")
    text = (tmp_path / "s.xml").read_text().replace('value="15"', 'value="5"')
    (tmp_path / "s.xml").write_text(text)
    a, b = load_mitsuba_xml(tmp_path / "s.xml").point_lights
    np.testing.assert_allclose(a.position, [1, 2, 3], atol=1e-6)
    np.testing.assert_allclose(a.direction, [0, 0, -1], atol=1e-6)
    assert a.intensity == (4.0, 5.0, 6.0) and (a.cutoff_angle, a.beam_width) == (30.0, 22.5)
    assert a.falloff == "linear" and b.direction == (0.0, 0.0, 1.0) and b.beam_width == 5.0
