"""Photon mapping: photon records, tracing from the lights, a sorted spatial hash grid and density
estimation (kernels, k-nearest and fixed-radius gathers)."""

from .grid import HashGrid as HashGrid
from .grid import Neighbors as Neighbors
from .grid import accumulate as accumulate
from .grid import build_grid as build_grid
from .grid import gather as gather
from .record import Photons as Photons
