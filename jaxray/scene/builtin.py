"""Built-in scenes, built in code (no file needed): ``load_scene("cornell-box")``.

``cornell-box`` is Mitsuba 3's ``cbox-rgb.xml`` (mitsuba-data ``scenes/cbox``), i.e. the measured
Cornell box in millimetres: every quad of ``meshes/cbox_*.obj`` below, fan-triangulated as Mitsuba's
OBJ loader does (corners 0-1-2, 0-2-3), the luminaire translated by -0.5 in y as in
``fragments/shapes.xml``, the RGB reflectances of ``fragments/bsdfs-rgb.xml``, the emitter of
``cbox-rgb.xml`` and the sensor/integrator of ``fragments/base.xml`` (with spp 64, not the file's 256).
``tests/test_scene_loading.py`` checks it against the XML import when the data folder exists.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .._errors import SceneError
from . import shapes as shp
from .description import Camera, IntegratorSettings, Material, Scene, Shape

Quad = tuple[tuple[float, float, float], ...]

#: Quads (4 corners, OBJ face order) per mesh of the Mitsuba cbox, in ``shapes.xml`` order.
CBOX_QUADS: dict[str, tuple[Quad, ...]] = {
    "cbox_luminaire": (((343.0, 548.8, 227.0), (343.0, 548.8, 332.0), (213.0, 548.8, 332.0), (213.0, 548.8, 227.0)),),
    "cbox_floor": (((552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)),),
    "cbox_ceiling": (
        ((556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)),
        # the light's rectangle, facing up (seen only from above, closes the ceiling's hole)
        ((213.0, 548.8, 227.0), (213.0, 548.8, 332.0), (343.0, 548.8, 332.0), (343.0, 548.8, 227.0)),
    ),
    "cbox_back": (((549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)),),
    "cbox_greenwall": (((0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)),),
    "cbox_redwall": (((552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)),),
    "cbox_smallbox": (
        ((130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)),
        ((290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)),
        ((130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)),
        ((82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)),
        ((240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)),
        ((290.0, 0.0, 114.0), (240.0, 0.0, 272.0), (82.0, 0.0, 225.0), (130.0, 0.0, 65.0)),
    ),
    "cbox_largebox": (
        ((423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)),
        ((423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)),
        ((472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)),
        ((314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)),
        ((265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)),
        ((472.0, 0.0, 406.0), (314.0, 0.0, 456.0), (265.0, 0.0, 296.0), (423.0, 0.0, 247.0)),
    ),
}  # fmt: skip

CBOX_MATERIAL_OF = {
    "cbox_luminaire": "light", "cbox_floor": "white", "cbox_ceiling": "white", "cbox_back": "white",
    "cbox_greenwall": "green", "cbox_redwall": "red", "cbox_smallbox": "box", "cbox_largebox": "box",
}  # fmt: skip

#: ``fragments/bsdfs-rgb.xml``: all ``diffuse``, one-sided.
CBOX_REFLECTANCE = {
    "box": (0.45, 0.30, 0.90),
    "white": (0.885809, 0.698859, 0.666422),
    "red": (0.570068, 0.0430135, 0.0443706),
    "green": (0.105421, 0.37798, 0.076425),
    "light": (0.936461, 0.740433, 0.705267),
}
#: ``cbox-rgb.xml``: area emitter on the luminaire.
CBOX_RADIANCE = (18.387, 10.9873, 2.75357)
#: ``fragments/shapes.xml``: ``<translate y="-0.5"/>`` on the luminaire.
CBOX_LUMINAIRE_OFFSET = (0.0, -0.5, 0.0)


def quads_to_mesh(quads) -> tuple[np.ndarray, np.ndarray]:
    """4 vertices per quad (nothing merged), fan-triangulated (0, 1, 2), (0, 2, 3)."""
    v = np.asarray(quads, np.float64).reshape(-1, 3)
    base = 4 * np.arange(len(quads))[:, None]
    f = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)
    return v, f.astype(np.int32)


def cornell_box() -> Scene:
    shapes = []
    for name, quads in CBOX_QUADS.items():
        v, f = quads_to_mesh(quads)
        if name == "cbox_luminaire":
            v = shp.transform_points(shp.translate(CBOX_LUMINAIRE_OFFSET), v)
        shapes.append(
            Shape(
                name=name,
                vertices=np.asarray(v, np.float32),
                faces=f,
                material=CBOX_MATERIAL_OF[name],
                emission=CBOX_RADIANCE if name == "cbox_luminaire" else None,
            )
        )
    camera = Camera(
        type="perspective",
        to_world=shp.lookat((278.0, 273.0, -800.0), (278.0, 273.0, -799.0), (0.0, 1.0, 0.0)),
        fov=39.3077,
        fov_axis="smaller",
        width=256,
        height=256,
        near_clip=10.0,
        far_clip=2800.0,
    )
    scene = Scene(
        shapes=tuple(shapes),
        materials={k: Material("diffuse", v, two_sided=False) for k, v in CBOX_REFLECTANCE.items()},
        camera=camera,
        integrator=IntegratorSettings(type="path", max_depth=6, rr_depth=5),
        accel="auto",
        spp=64,
        source="cornell-box",
    )
    return scene.validate()


BUILTIN_SCENES: dict[str, Callable[[], Scene]] = {"cornell-box": cornell_box}


def builtin_scene(name: str) -> Scene:
    try:
        make = BUILTIN_SCENES[name]
    except KeyError:
        raise SceneError(
            f"{name}: no built-in scene of that name; built-in scenes: {', '.join(BUILTIN_SCENES)}"
        ) from None
    return make()
