"""Pure batched tensor maths of torchmotion, no state (see DESIGN.md section 2).

Every model, filter and aligner in torchmotion calls these functions; each takes all of its inputs explicitly.
Gaussian algebra (``gaussian``, ``conditioning``), phase interpolation (``interpolation``), time warping
(``dtw``, ``soft_dtw``, ``streaming_dtw``) and the online estimators (``phase_filter``, ``mhe``, ``intent``).

The functions ``dtw`` and ``soft_dtw`` are not re-exported here: they share their modules' names, and binding
them on the package would shadow the modules (``import torchmotion.functional.dtw`` would return the function).
Call them as ``torchmotion.functional.dtw.dtw`` / ``torchmotion.functional.soft_dtw.soft_dtw``.
"""

from torchmotion.functional.conditioning import condition
from torchmotion.functional.dtw import DTWMatches, DTWResult, dtw_matches, local_minima, warping_path
from torchmotion.functional.gaussian import (
    NotPSDError,
    NumericalWarning,
    linear_gaussian_log_prob,
    linear_gaussian_mean_var,
    linear_gaussian_moments,
    marginal,
    psd_safe_cholesky,
)
from torchmotion.functional.intent import evenly_spread, intent_log_posterior, masked_linear_gaussian_log_prob
from torchmotion.functional.interpolation import cubic_spline_evaluate, linear_interpolate, natural_cubic_spline
from torchmotion.functional.mhe import full_horizon_mhe, mhe_phase_speed
from torchmotion.functional.phase_filter import DEFAULT_P0, DEFAULT_V0, PhaseFilterResult, iekf_phase_update
from torchmotion.functional.soft_dtw import SoftOnset, soft_dtw_onset
from torchmotion.functional.streaming_dtw import (
    OnsetMatch,
    slot_starts,
    soft_streaming_dtw_onset,
    spring_match,
    spring_update,
    streaming_dtw_match,
    streaming_dtw_update,
)

__all__ = [
    "DEFAULT_P0",
    "DEFAULT_V0",
    "DTWMatches",
    "DTWResult",
    "NotPSDError",
    "NumericalWarning",
    "OnsetMatch",
    "PhaseFilterResult",
    "SoftOnset",
    "condition",
    "cubic_spline_evaluate",
    "dtw_matches",
    "evenly_spread",
    "full_horizon_mhe",
    "iekf_phase_update",
    "intent_log_posterior",
    "linear_gaussian_log_prob",
    "linear_gaussian_mean_var",
    "linear_gaussian_moments",
    "linear_interpolate",
    "local_minima",
    "marginal",
    "masked_linear_gaussian_log_prob",
    "mhe_phase_speed",
    "natural_cubic_spline",
    "psd_safe_cholesky",
    "slot_starts",
    "soft_dtw_onset",
    "soft_streaming_dtw_onset",
    "spring_match",
    "spring_update",
    "streaming_dtw_match",
    "streaming_dtw_update",
    "warping_path",
]
