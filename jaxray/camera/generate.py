"""Primary rays for the perspective (pinhole) and orthographic cameras (single ray; vmap outside).

Camera space follows Mitsuba: the camera looks along +z, +y is up and +x points to the image's
left, so pixel column 0 is at camera +x."""

import jax.numpy as jnp
from jaxtyping import Array, Float

from ..geometry.frame import normalize
from ..scene.arrays import CameraArrays


def generate_ray(
    cam: CameraArrays, film_xy: Float[Array, "2"]
) -> tuple[Float[Array, "3"], Float[Array, "3"], Float[Array, ""]]:
    """Ray through the continuous film position ``film_xy`` (pixels, origin at the top-left).

    Returns (origin, unit direction, tmax). The origin is moved to the near clip plane.
    """
    sx = film_xy[0] / cam.width
    sy = film_xy[1] / cam.height
    x = (1.0 - 2.0 * sx) * cam.half_extent[0]
    y = (1.0 - 2.0 * sy) * cam.half_extent[1]
    m = cam.to_world
    rot, eye = m[:3, :3], m[:3, 3]
    if cam.orthographic:
        o_cam = jnp.stack([x, y, jnp.zeros_like(x)])
        d = normalize(rot @ jnp.array([0.0, 0.0, 1.0], film_xy.dtype))
        o = rot @ o_cam + eye + d * cam.near_clip
        return o, d, cam.far_clip - cam.near_clip
    d_cam = jnp.stack([x, y, jnp.ones_like(x)])
    inv_len = 1.0 / jnp.linalg.norm(d_cam)
    d = normalize(rot @ d_cam)
    # The near/far planes are planes z = const in camera space, as in Mitsuba.
    o = eye + d * (cam.near_clip / inv_len)
    tmax = (cam.far_clip - cam.near_clip) / inv_len
    return o, d, tmax
