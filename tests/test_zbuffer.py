"""The rasteriser finds the same primary hits as ray casting (depth, face id), and the zbuffer
integrator's images equal the raycast integrator's."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import jaxray
from jaxray.integrators.raycast import aov_buffers
from jaxray.integrators.zbuffer import pixel_rays, rasterize
from jaxray.scene import shapes as shp
from jaxray.scene.arrays import scene_arrays
from jaxray.scene.description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape

from .helpers import sphere_cavity

CENTRE = jnp.full((2,), 0.5, jnp.float32)


@jax.jit
def _raster(arrays):
    o, d, tmax = pixel_rays(arrays, CENTRE)
    return rasterize(arrays, o, d, tmax, CENTRE, block=8)


def ball(camera_type: str, res: int = 32) -> Scene:
    """An icosphere (320 faces: many shared edges and silhouettes) over a floor."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=1.0)
    floor_v = np.array([[-3, -1, -3], [3, -1, -3], [3, -1, 3], [-3, -1, 3]], np.float32)
    to_world = shp.lookat((0.5, 1.5, -4.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0))
    cam = Camera(type=camera_type, to_world=to_world, fov=45.0, scale=1.6, width=res, height=res,
                 near_clip=0.1, far_clip=100.0)
    return Scene(
        shapes=(
            Shape("ball", np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32), "w"),
            Shape("floor", floor_v, np.array([[0, 2, 1], [0, 3, 2]], np.int32), "w"),
        ),
        materials={"w": Material(reflectance=(0.7,) * 3)},
        camera=cam,
        point_lights=(PointLight((2.0, 4.0, -2.0), (20.0,) * 3),),
        spp=1,
        source="<ball>",
    ).validate()


def cbox(res=32):
    s = jaxray.load_scene("cornell-box")
    return s.replace(camera=dataclasses.replace(s.camera, width=res, height=res))


SCENES = {
    "cornell-box": cbox,
    "ball-perspective": lambda: ball("perspective"),
    "ball-orthographic": lambda: ball("orthographic"),
    # camera inside a closed sphere: most faces cross the near plane or lie behind the camera
    "inside-sphere": lambda: sphere_cavity(subdivisions=2, width=32, height=32),
}


@pytest.mark.parametrize("name", SCENES)
def test_rasterised_depth_and_prim_equal_raycast(name):
    scene = SCENES[name]()
    arrays, _ = scene_arrays(scene)
    ref = aov_buffers(arrays)
    hits = _raster(arrays)
    h, w = scene.camera.height, scene.camera.width
    prim = np.asarray(hits.prim).reshape(h, w)
    ref_prim = np.asarray(ref.prim)
    assert (ref_prim >= 0).mean() > 0.3
    # Pixel centres on a shared edge may go to either face: a bounded fraction, nothing else.
    same = prim == ref_prim
    assert same.mean() >= 0.98, same.mean()
    t, ref_t = np.asarray(hits.t).reshape(h, w), np.asarray(ref.t)
    np.testing.assert_array_equal(np.isinf(t), np.isinf(ref_t))
    hit = same & (ref_prim >= 0)
    np.testing.assert_allclose(t[hit], ref_t[hit], rtol=2e-5)
    # Where the faces differ, the depths still agree (an edge shared by both).
    differ = ~same & (ref_prim >= 0)
    np.testing.assert_allclose(t[differ], ref_t[differ], rtol=1e-3)
    uv, ref_uv = np.asarray(hits.uv).reshape(h, w, 2), np.asarray(ref.uv)
    np.testing.assert_allclose(uv[hit], ref_uv[hit], atol=1e-4)


def test_zbuffer_integrator_images_equal_raycast():
    """Same images through ``render``: depth AOV and shaded (Phong, shadow rays), pixel centres."""
    scene = ball("perspective")  # the resolution of the test above: its programs are reused
    prim = np.asarray(aov_buffers(scene).prim)
    for mode in ("depth", "phong"):
        img = {}
        for t in ("raycast", "zbuffer"):
            integ = IntegratorSettings(type=t, params=(("jitter", False), ("mode", mode)))
            img[t] = jaxray.render(scene.replace(integrator=integ), spp=1, progress=False).image
        hits = _raster(scene_arrays(scene)[0])
        same = np.asarray(hits.prim).reshape(prim.shape) == prim
        np.testing.assert_allclose(img["zbuffer"][same], img["raycast"][same], rtol=1e-4,
                                   atol=1e-6)


def test_zbuffer_spp_sums_samples():
    """AOV modes rasterise at the pixel centres: every sample is the same, the mean equals one."""
    scene = cbox(16).replace(integrator=IntegratorSettings(type="zbuffer", spp_per_pass=3,
                                                           params=(("mode", "depth"),)))
    one = jaxray.render(scene, spp=1, progress=False).image
    three = jaxray.render(scene, spp=3, progress=False).image
    np.testing.assert_allclose(three, one, rtol=1e-6)
