"""Material registry: ``make("roughconductor", alpha=0.2, material="Au")`` builds a BSDF from a
config-style type name and plain-Python parameters, validating each parameter (``ValueError``
naming the parameter, the value and the expected range)."""

import math
from collections.abc import Callable

from .base import AbstractBSDF
from .conductor import Mirror, RoughConductor, SmoothConductor, conductor_ior
from .dielectric import RoughDielectric, SmoothDielectric
from .diffuse import Diffuse
from .microfacet import GGX, Beckmann, TorranceSparrow
from .oren_nayar import OrenNayar
from .phong import BlinnPhong, Phong

#: type name -> class
REGISTRY: dict[str, type[AbstractBSDF]] = {
    "diffuse": Diffuse,
    "oren_nayar": OrenNayar,
    "phong": Phong,
    "blinn_phong": BlinnPhong,
    "torrance_sparrow": TorranceSparrow,
    "roughconductor": RoughConductor,
    "conductor": SmoothConductor,
    "dielectric": SmoothDielectric,
    "roughdielectric": RoughDielectric,
    "mirror": Mirror,
}


def _numbers(type_, name, value, rgb):
    if isinstance(value, (bool, str)):
        raise ValueError(  # noqa: TRY004 (config errors are ValueErrors, house style)
            f"{type_}.{name} is {value!r}; expected a number" + (" or RGB" if rgb else "")
        )
    if rgb and isinstance(value, (list, tuple)):
        if len(value) != 3:
            raise ValueError(f"{type_}.{name} is {value!r}; expected a number or 3 numbers (RGB)")
        vals = list(value)
    else:
        vals = [value]
    out = []
    for v in vals:
        try:
            x = float(v)
        except (TypeError, ValueError):
            raise ValueError(
                f"{type_}.{name} is {value!r}; expected a number"
                + (" or 3 numbers (RGB)" if rgb else "")
            ) from None
        if not math.isfinite(x):
            raise ValueError(f"{type_}.{name} is {value!r}; expected finite values")
        out.append(x)
    return out


def _range(lo, hi, lo_open=False, rgb=False, desc=None) -> Callable:
    def check(type_, name, value):
        for x in _numbers(type_, name, value, rgb):
            bad = (x <= lo if lo_open else x < lo) or (hi is not None and x > hi)
            if bad:
                rng = desc or ("(" if lo_open else "[") + f"{lo}, " + (
                    f"{hi}]" if hi is not None else "inf)"
                )
                raise ValueError(f"{type_}.{name} is {value!r}; expected values in {rng}")
        return tuple(value) if rgb and isinstance(value, (list, tuple)) else value

    return check


def _bool(type_, name, value):
    if not isinstance(value, bool):
        raise ValueError(f"{type_}.{name} is {value!r}; expected true or false")  # noqa: TRY004
    return value


def _choice(*options):
    def check(type_, name, value):
        if not isinstance(value, str) or value.lower() not in options:
            raise ValueError(f"{type_}.{name} is {value!r}; expected one of {list(options)}")
        return value.lower()

    return check


def _material(type_, name, value):
    if not isinstance(value, str):
        raise ValueError(  # noqa: TRY004
            f"{type_}.{name} is {value!r}; expected a metal name such as 'Au'"
        )
    try:
        conductor_ior(value)
    except ValueError as e:
        raise ValueError(f"{type_}.{name}: {e}") from None
    return value


_RGB01 = _range(0.0, 1.0, rgb=True)
_POS = _range(0.0, None, lo_open=True)
_POS_RGB = _range(0.0, None, lo_open=True, rgb=True)
_NONNEG = _range(0.0, None)
_NONNEG_RGB = _range(0.0, None, rgb=True)
_EXPONENT = _range(0.0, 1e6)
_ALPHA = _range(0.0, 10.0, lo_open=True)

_PARAMS: dict[str, dict[str, Callable]] = {
    "diffuse": {"reflectance": _RGB01, "two_sided": _bool},
    "oren_nayar": {"reflectance": _RGB01, "sigma": _range(0.0, math.pi / 2), "two_sided": _bool},
    "phong": {"specular": _RGB01, "exponent": _EXPONENT, "two_sided": _bool},
    "blinn_phong": {"specular": _RGB01, "exponent": _EXPONENT, "two_sided": _bool},
    "torrance_sparrow": {
        "alpha": _ALPHA,
        "eta": _POS_RGB,
        "k": _NONNEG_RGB,
        "specular": _RGB01,
        "two_sided": _bool,
    },
    "roughconductor": {
        "distribution": _choice("ggx", "beckmann"),
        "alpha": _ALPHA,
        "material": _material,
        "eta": _NONNEG_RGB,
        "k": _NONNEG_RGB,
        "specular_reflectance": _RGB01,
        "two_sided": _bool,
    },
    "conductor": {
        "material": _material,
        "eta": _NONNEG_RGB,
        "k": _NONNEG_RGB,
        "specular_reflectance": _RGB01,
        "two_sided": _bool,
    },
    "dielectric": {
        "eta": _POS,
        "int_ior": _POS,
        "ext_ior": _POS,
        "specular_reflectance": _RGB01,
        "specular_transmittance": _RGB01,
        "importance": _bool,
    },
    "mirror": {"reflectance": _RGB01, "two_sided": _bool},
}
_PARAMS["roughdielectric"] = {
    **_PARAMS["dielectric"],
    "distribution": _choice("ggx", "beckmann"),
    "alpha": _ALPHA,
}


#: Types whose BSDF has only delta lobes (no next-event estimation at their surfaces).
DELTA_TYPES = frozenset({"mirror", "conductor", "dielectric"})
#: Types that transmit light (a surface behind them can receive caustics).
TRANSMISSIVE_TYPES = frozenset({"dielectric", "roughdielectric"})


def parameter_names(type: str) -> tuple[str, ...]:
    """Parameters ``make(type, ...)`` accepts."""
    if type not in _PARAMS:
        raise ValueError(f"material type is {type!r}; expected one of {sorted(REGISTRY)}")
    return tuple(_PARAMS[type])


def make(type: str, **params) -> AbstractBSDF:
    """Build the BSDF registered as ``type`` from validated plain parameters.

    Conductors take either ``material`` (``Au``, ``Ag``, ``Cu``, ``Al`` or their English names)
    or ``eta``/``k``; ``roughconductor`` also ``distribution`` (``ggx`` default, ``beckmann``) and
    ``alpha`` (default 0.1). ``dielectric`` and ``roughdielectric`` take ``eta`` or
    ``int_ior``/``ext_ior`` (``eta = int_ior / ext_ior``, defaults bk7 glass over air);
    ``roughdielectric`` also ``distribution`` and ``alpha``.
    """
    if type not in REGISTRY:
        raise ValueError(f"material type is {type!r}; expected one of {sorted(REGISTRY)}")
    spec = _PARAMS[type]
    for name in params:
        if name not in spec:
            raise ValueError(f"{type} has no parameter {name!r}; expected some of {sorted(spec)}")
    p = {name: spec[name](type, name, value) for name, value in params.items()}
    if type in ("roughconductor", "conductor") and "material" in p:
        if "eta" in p or "k" in p:
            raise ValueError(f"{type}.material is given together with eta/k; expected one")
        p["eta"], p["k"] = conductor_ior(p.pop("material"))
    if type in ("roughconductor", "roughdielectric"):
        dist = {"ggx": GGX, "beckmann": Beckmann}[p.pop("distribution", "ggx")]
        p["distribution"] = dist(p.pop("alpha", 0.1))
    if type in ("dielectric", "roughdielectric"):
        if "eta" in p and ("int_ior" in p or "ext_ior" in p):
            raise ValueError(f"{type}.eta is given together with int_ior/ext_ior; expected one")
        if "int_ior" in p or "ext_ior" in p:
            p["eta"] = p.pop("int_ior", 1.5046) / p.pop("ext_ior", 1.000277)
    return REGISTRY[type](**p)
