"""Pure batched tensor maths of torchmotion, no state (see DESIGN.md section 2).

Every model and filter in torchmotion calls these functions; each takes all of its inputs explicitly.
"""

from torchmotion.functional.conditioning import condition
from torchmotion.functional.gaussian import (
    NotPSDError,
    NumericalWarning,
    linear_gaussian_log_prob,
    linear_gaussian_mean_var,
    linear_gaussian_moments,
    marginal,
    psd_safe_cholesky,
)
from torchmotion.functional.interpolation import cubic_spline_evaluate, linear_interpolate, natural_cubic_spline

__all__ = [
    "NotPSDError",
    "NumericalWarning",
    "condition",
    "cubic_spline_evaluate",
    "linear_gaussian_log_prob",
    "linear_gaussian_mean_var",
    "linear_gaussian_moments",
    "linear_interpolate",
    "marginal",
    "natural_cubic_spline",
    "psd_safe_cholesky",
]
