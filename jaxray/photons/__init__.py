"""Photon mapping: photon records, tracing from the lights, a sorted spatial hash grid and density
estimation (kernels, k-nearest and fixed-radius gathers). See docs/photon-mapping.md."""

from .estimate import kernel_weight as kernel_weight
from .estimate import radiance_knn as radiance_knn
from .estimate import radiance_radius as radiance_radius
from .grid import HashGrid as HashGrid
from .grid import Neighbors as Neighbors
from .grid import accumulate as accumulate
from .grid import build_grid as build_grid
from .grid import gather as gather
from .record import Photons as Photons
from .tracing import emit_photons as emit_photons
from .tracing import trace_photons as trace_photons
