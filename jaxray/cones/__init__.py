"""The cone estimator (the thesis's proposal): photon density estimation with normalised,
differentiable kernels (the Gaussian cone among them), radius models fitted with optimistix, and a
view-independent voxel octree cache of photon irradiance. See docs/cone-estimator.md."""

from .estimate import AdaptiveRadius as AdaptiveRadius
from .estimate import ConeProblem as ConeProblem
from .estimate import GlobalRadius as GlobalRadius
from .estimate import MapGather as MapGather
from .estimate import PerMapRadius as PerMapRadius
from .estimate import kernel_sum as kernel_sum
from .estimate import problem_image as problem_image
from .estimate import radius_model as radius_model
from .estimate import view_problem as view_problem
from .fit import FitResult as FitResult
from .fit import fit_radius as fit_radius
from .fit import model_for as model_for
from .kernels import KERNELS as KERNELS
