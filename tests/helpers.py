"""Small scenes built in code for tests (no files needed)."""

import numpy as np
import trimesh

from jaxray.scene.description import Camera, IntegratorSettings, Material, PointLight, Scene, Shape


def sphere_cavity(
    *,
    albedo: float = 0.5,
    emission: float | None = 1.0,
    point_intensity: float | None = None,
    radius: float = 1.0,
    subdivisions: int = 3,
    max_depth: int = 6,
    rr_depth: int = 5,
    width: int = 16,
    height: int = 16,
    center=(0.0, 0.0, 0.0),
) -> Scene:
    """A closed diffuse sphere seen from its centre, faces wound inwards (normals point inside).

    With a uniform emitter on the sphere the cavity is a furnace: every pixel's expected radiance is
    ``Le * sum_{k<max_depth} albedo^k``.
    """
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    vertices = np.asarray(mesh.vertices, np.float32) + np.asarray(center, np.float32)
    faces = np.asarray(mesh.faces, np.int32)[:, ::-1].copy()  # inward winding
    shape = Shape(
        name="cavity",
        vertices=vertices,
        faces=faces,
        material="wall",
        emission=None if emission is None else (emission,) * 3,
    )
    to_world = np.eye(4)
    to_world[:3, 3] = center
    lights = ()
    if point_intensity is not None:
        lights = (PointLight(position=tuple(center), intensity=(point_intensity,) * 3),)
    return Scene(
        shapes=(shape,),
        materials={"wall": Material(reflectance=(albedo,) * 3)},
        camera=Camera(
            to_world=to_world,
            fov=60.0,
            width=width,
            height=height,
            near_clip=1e-3 * radius,
            far_clip=10 * radius,
        ),
        point_lights=lights,
        integrator=IntegratorSettings(max_depth=max_depth, rr_depth=rr_depth, spp_per_pass=8),
        spp=16,
        source="<sphere cavity>",
    ).validate()
