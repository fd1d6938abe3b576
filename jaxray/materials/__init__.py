"""BSDF library (local shading frame, one sample per call; vmap outside)."""

from .base import AbstractBSDF as AbstractBSDF
from .base import BSDFSample as BSDFSample
from .conductor import CONDUCTOR_PRESETS as CONDUCTOR_PRESETS
from .conductor import Mirror as Mirror
from .conductor import RoughConductor as RoughConductor
from .conductor import SmoothConductor as SmoothConductor
from .conductor import conductor_ior as conductor_ior
from .dielectric import RoughDielectric as RoughDielectric
from .dielectric import SmoothDielectric as SmoothDielectric
from .diffuse import Diffuse as Diffuse
from .fresnel import fresnel_conductor as fresnel_conductor
from .fresnel import fresnel_dielectric as fresnel_dielectric
from .fresnel import fresnel_dielectric_polarized as fresnel_dielectric_polarized
from .microfacet import GGX as GGX
from .microfacet import AbstractMicrofacetDistribution as AbstractMicrofacetDistribution
from .microfacet import Beckmann as Beckmann
from .microfacet import TorranceSparrow as TorranceSparrow
from .oren_nayar import OrenNayar as OrenNayar
from .phong import BlinnPhong as BlinnPhong
from .phong import Phong as Phong
from .registry import REGISTRY as REGISTRY
from .registry import make as make
