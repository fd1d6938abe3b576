"""Point and spot lights: one radiant intensity function ``I(w)`` for every consumer.

A point light is a spot light whose cone is the whole sphere. A spot light at ``position`` has
an axis ``direction`` (unit), a full-intensity half angle ``beam_width`` and a cutoff half angle
``cutoff_angle >= beam_width``; its intensity in the unit direction ``w`` (from the light) is

    I(w) = intensity * falloff(theta),   theta = angle between w and the axis,

with ``falloff = 1`` for ``theta <= beam_width``, 0 for ``theta >= cutoff_angle`` and, in the
transition, one of three peers' curves (so a scene renders the same as in the renderer it comes
from):

* ``"linear"`` (Mitsuba 3's ``spot``): linear in the angle, ``(cutoff - theta) / (cutoff - beam)``;
* ``"pbrt-v3"`` (pbrt-v3's ``SpotLight::Falloff``): ``delta^4``, ``delta = (cos theta - cos
  cutoff) / (cos beam - cos cutoff)``;
* ``"smoothstep"`` (pbrt-v4's ``SpotLight::I``): ``smoothstep(cos cutoff, cos beam, cos theta)``.

Power, the integral of ``I`` over the sphere, is ``intensity * 2 pi * (1 - cos beam + T)`` with
the transition's share ``T`` (exact integrals of the curves over the cone, ``c = cos theta``):
linear ``cos a - (sin b - sin a) / (b - a)`` (``a = beam``, ``b = cutoff``; ``int (b - theta) sin
theta d theta = (b - a) cos a - (sin b - sin a)``), pbrt-v3 ``(cos a - cos b) / 5``, smoothstep
``(cos a - cos b) / 2``. A point light: ``a = b = pi``, power ``4 pi intensity``.

Emission samples a direction uniformly in the cutoff cone's solid angle (the whole sphere for a
point light) and weights it by the falloff: ``I(w) / pdf = I(w) * 2 pi (1 - cos cutoff)``, so the
photons' expected total flux is the power above.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, Int

from ..geometry.frame import coordinate_system, to_world

#: Transition curves by name; the index is the kind stored in the scene arrays.
FALLOFFS = ("linear", "pbrt-v3", "smoothstep")


def falloff(
    cos_theta: Float[Array, ""],
    beam: Float[Array, ""],
    cutoff: Float[Array, ""],
    kind: Int[Array, ""],
) -> Float[Array, ""]:
    """The falloff curve at ``cos_theta`` for half angles ``beam <= cutoff`` (radians)."""
    cos_a, cos_b = jnp.cos(beam), jnp.cos(cutoff)
    width = cutoff - beam
    wide = width > 0
    theta = jnp.arccos(jnp.clip(cos_theta, -1.0, 1.0))
    linear = (cutoff - theta) / jnp.where(wide, width, 1.0)
    dc = cos_a - cos_b
    wide_c = dc > 0
    t = jnp.clip((cos_theta - cos_b) / jnp.where(wide_c, dc, 1.0), 0.0, 1.0)
    quartic = (t * t) * (t * t)
    smooth = t * t * (3.0 - 2.0 * t)
    trans = jnp.where(kind == 0, jnp.clip(linear, 0.0, 1.0), jnp.where(kind == 1, quartic, smooth))
    # cos(pi) rounds above -1 in float32: a cone of half angle pi is the whole sphere
    inside = (cos_theta > cos_b) | (cutoff >= math.pi)
    full = (cos_theta >= cos_a) | (beam >= math.pi)
    return jnp.where(full, 1.0, jnp.where(inside & wide, trans, 0.0)) * inside


def cone_factor(beam: float, cutoff: float, kind: str) -> float:
    """``int falloff d omega / (2 pi)`` over the sphere (host side, float64): power = intensity
    * 2 pi * this (2 for a point light)."""
    a, b = beam, cutoff
    ca, cb = math.cos(a), math.cos(b)
    if b <= a:
        trans = 0.0
    elif kind == "linear":
        trans = ca - (math.sin(b) - math.sin(a)) / (b - a)
    elif kind == "pbrt-v3":
        trans = (ca - cb) / 5.0
    elif kind == "smoothstep":
        trans = (ca - cb) / 2.0
    else:
        raise ValueError(f"falloff is {kind!r}; expected one of {FALLOFFS}")
    return (1.0 - ca) + trans


def powers(intensity: np.ndarray, beam: np.ndarray, cutoff: np.ndarray, kinds) -> np.ndarray:
    """(L, 3) radiant power (W per channel) of point/spot lights."""
    f = np.array([cone_factor(a, b, k) for a, b, k in zip(beam, cutoff, kinds)], np.float64)
    return 2.0 * np.pi * f.reshape(-1, 1) * np.asarray(intensity, np.float64).reshape(-1, 3)


def intensity(scene, j: Int[Array, ""], w: Float[Array, " 3"]) -> Float[Array, " 3"]:
    """Radiant intensity (W/sr) of point light ``j`` towards the unit direction ``w`` (from the
    light)."""
    if not scene.has_spot_lights:
        return scene.point_intensity[j]
    cos_theta = jnp.dot(scene.point_axis[j], w)
    f = falloff(cos_theta, scene.point_beam[j], scene.point_cutoff[j], scene.point_falloff[j])
    return scene.point_intensity[j] * f


def sample_emission(
    scene, j: Int[Array, ""], u: Float[Array, " 2"]
) -> tuple[Float[Array, " 3"], Float[Array, " 3"], Float[Array, ""]]:
    """A direction uniform in light ``j``'s cutoff cone: (direction, ``I(w) / pdf``, pdf)."""
    cos_max = jnp.where(scene.point_cutoff[j] >= math.pi, -1.0, jnp.cos(scene.point_cutoff[j]))
    one_minus = 1.0 - cos_max
    cos_t = 1.0 - u[0] * one_minus
    sin_t = jnp.sqrt(jnp.maximum(1.0 - cos_t * cos_t, 0.0))
    phi = 2.0 * jnp.pi * u[1]
    axis = scene.point_axis[j]
    s, t = coordinate_system(axis)
    d = to_world(jnp.stack([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t]), s, t, axis)
    solid = 2.0 * jnp.pi * one_minus
    return d, intensity(scene, j, d) * solid, 1.0 / solid


def emission_pdf(scene, j: Int[Array, ""], w: Float[Array, " 3"]) -> Float[Array, ""]:
    """Solid-angle density of :func:`sample_emission` at the unit direction ``w``."""
    cutoff = scene.point_cutoff[j]
    cos_max = jnp.where(cutoff >= math.pi, -1.0, jnp.cos(cutoff))
    inside = (jnp.dot(scene.point_axis[j], w) >= cos_max) | (cutoff >= math.pi)
    return jnp.where(inside, 1.0 / (2.0 * jnp.pi * (1.0 - cos_max)), 0.0)
