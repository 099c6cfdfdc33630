"""The noise parameters of the online pipeline: one set, used by :class:`~torchmotion.online.MotionPredictor` and by
tuning alike.

Each parameter is positive and spans orders of magnitude, so it is stored GPyTorch-style as an unconstrained
``raw_<name>`` ``nn.Parameter`` and read through a property, ``value = unit * exp(raw)``. A gradient step on the raw
value is a *relative* change of the value, the same for all of them (what Adam needs to move ``Q ~ 1e-3`` and an R
scale near one at one learning rate). ``unit`` is a fixed constant per parameter, never learned:

======================== ============== ============================================= =========================
name                     DESIGN.md      meaning                                       unit
======================== ============== ============================================= =========================
``process_noise``        ``Q``          phase-speed random walk, variance per second  the stream rate (raw = log
                                        (``(1/s)^2`` per s; the IEKF adds             of Q per sample, what the
                                        ``process_noise / rate`` per sample)          step adds)
``noise_scale``          scale of ``R`` ``R = noise_scale * sigma_avg^2 I`` (IEKF)    1
``conditioning_noise``   ``rho_cond^2`` process noise of the conditioning, ``I_m``    1
``initial_variance``     ``P0``         prior variance of the phase speed (IEKF; the  1
                                        belief's speed prior)
``gamma``                ``gamma``      soft-DTW temperature (squared data units)     1
``observation_noise_     ``Sigma_y``    multiplier of every model's observation       1
scale``                  scale          noise in intent, belief, conditioning and
                                        prediction
``belief_obs_weight``    belief         weight of each sample's log-likelihood in     0.1
                         temperature    the phase belief
======================== ============== ============================================= =========================

The units are chosen so that the parameters the predictor already had as log-parameters keep their raw values
(``raw = log(value)``, ``log(Q per sample)``) and the two added here start at ``raw = 0`` at their defaults: a
predictor built from a default :class:`~torchmotion.online.OnlineConfig` computes with exactly the numbers it did
before this module existed. :class:`OnlineConfig` fields are the initial values (``process_noise`` there is per
sample at the stream rate, as the YAML configs always had it).

Plain PyTorch (no Lightning): tuning learns this module inside the predictor, and the tuned values are the
predictor's parameters (:meth:`OnlineParameters.config_values` writes them back as OnlineConfig fields).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

__all__ = ["OnlineParameters", "PARAMETER_NAMES", "parameters_read"]

#: every noise parameter, in this order in checkpoints and logs
PARAMETER_NAMES: tuple[str, ...] = ("process_noise", "noise_scale", "conditioning_noise", "initial_variance", "gamma",
                                    "observation_noise_scale", "belief_obs_weight")
#: fixed units (see the module docstring); process_noise's is the stream rate, given at construction
_UNITS = {"noise_scale": 1.0, "conditioning_noise": 1.0, "initial_variance": 1.0, "gamma": 1.0,
          "observation_noise_scale": 1.0, "belief_obs_weight": 0.1}


def parameters_read(config, onset_detected: bool = True) -> tuple[str, ...]:
    """The noise parameters that the pipeline of ``config`` (an :class:`~torchmotion.online.OnlineConfig`) reads,
    in :data:`PARAMETER_NAMES` order: ``Q`` and the ``R`` scale only with the IEKF or MHE (not with the phase
    belief), the belief's temperature only with the belief, ``gamma`` only where the soft-DTW onset detects the
    motion (``onset_detected=False``: the motion starts at a labelled onset, no detection runs). A parameter that is
    not read gets no gradient, which a distributed optimiser (DDP) takes for an error.
    """
    belief = config.phase == "belief"
    read = {"conditioning_noise", "initial_variance", "observation_noise_scale"}
    read |= {"belief_obs_weight"} if belief else {"process_noise", "noise_scale"}
    if onset_detected and config.onset == "soft_dtw":
        read.add("gamma")
    return tuple(name for name in PARAMETER_NAMES if name in read)


class OnlineParameters(nn.Module):
    """The positive noise parameters of the online pipeline, ``value = unit * exp(raw_<name>)``.

    Args:
        values: initial value of every name of :data:`PARAMETER_NAMES` (``process_noise`` per second).
        rate: the stream's sampling rate (Hz): the unit of ``process_noise``.
        dtype: dtype of the raw parameters (the predictor's).
        tune: names that receive gradients (default: all); the others are stored with ``requires_grad=False``.

    Example:
        >>> p = OnlineParameters.from_config(__import__("torchmotion").online.OnlineConfig(), rate=100.0)
        >>> round(float(p.conditioning_noise), 6), round(float(p.process_noise_per_sample), 9)
        (0.001, 1.5e-05)
        >>> round(float(p.process_noise), 6)  # per second
        0.0015
    """

    def __init__(self, values: dict[str, float], rate: float, dtype: torch.dtype | None = None,
                 tune: tuple[str, ...] | list[str] | None = None) -> None:
        super().__init__()
        missing = [n for n in PARAMETER_NAMES if n not in values]
        unknown = sorted(set(values) - set(PARAMETER_NAMES))
        if missing or unknown:
            raise ValueError(f"OnlineParameters: missing {missing}, unknown {unknown}; names: {list(PARAMETER_NAMES)}")
        if not (math.isfinite(float(rate)) and float(rate) > 0):
            raise ValueError(f"OnlineParameters: rate must be a finite positive number of Hz, got {rate!r}")
        tune = PARAMETER_NAMES if tune is None else tuple(tune)
        unknown = sorted(set(tune) - set(PARAMETER_NAMES))
        if unknown:
            raise ValueError(f"unknown noise parameter(s) {unknown} to tune; known: {list(PARAMETER_NAMES)}")
        self.rate = float(rate)
        dtype = dtype or torch.get_default_dtype()
        for name in PARAMETER_NAMES:
            self.register_parameter(f"raw_{name}", nn.Parameter(torch.tensor(self._raw(name, values[name]), dtype=dtype),
                                                                requires_grad=name in tune))

    def _unit(self, name: str) -> float:
        return self.rate if name == "process_noise" else _UNITS[name]

    def _raw(self, name: str, value) -> float:
        v = float(value)
        if isinstance(value, bool) or not (math.isfinite(v) and v > 0):
            raise ValueError(f"noise parameter {name!r} must be a finite positive number, got {value!r}")
        return math.log(v / self._unit(name)) if self._unit(name) != 1.0 else math.log(v)

    @classmethod
    def from_config(cls, config, rate: float, dtype: torch.dtype | None = None,
                    tune: tuple[str, ...] | list[str] | None = None) -> "OnlineParameters":
        """The initial values of an :class:`~torchmotion.online.OnlineConfig` (its ``process_noise`` per sample)."""
        p = cls({**{n: getattr(config, n) for n in PARAMETER_NAMES if n != "process_noise"},
                 "process_noise": 1.0}, rate, dtype, tune)
        with torch.no_grad():  # log of the per-sample Q itself (not of rate * Q / rate: one rounding less)
            p.raw_process_noise.fill_(math.log(float(config.process_noise)))
        return p

    def value(self, name: str) -> Tensor:
        """The positive value of ``name`` (a 0-d tensor in the graph)."""
        raw = getattr(self, f"raw_{name}")
        unit = self._unit(name)
        return raw.exp() if unit == 1.0 else raw.exp() * unit

    process_noise = property(lambda self: self.value("process_noise"), doc="``Q`` per second.")
    noise_scale = property(lambda self: self.value("noise_scale"), doc="``R = noise_scale sigma_avg^2 I``.")
    conditioning_noise = property(lambda self: self.value("conditioning_noise"), doc="``rho_cond^2``.")
    initial_variance = property(lambda self: self.value("initial_variance"), doc="``P0``.")
    gamma = property(lambda self: self.value("gamma"), doc="soft-DTW temperature.")
    observation_noise_scale = property(lambda self: self.value("observation_noise_scale"), doc="``Sigma_y`` scale.")
    belief_obs_weight = property(lambda self: self.value("belief_obs_weight"), doc="the belief's temperature.")

    @property
    def process_noise_per_sample(self) -> Tensor:
        """``Q`` added per sample by the IEKF (``process_noise / rate``)."""
        return self.raw_process_noise.exp()

    def values(self) -> dict[str, float]:
        """Detached plain values by name (``process_noise`` per second)."""
        return {n: float(self.value(n).detach()) for n in PARAMETER_NAMES}

    def set_values(self, **values: float) -> None:
        """Set values by name (``process_noise`` per second), e.g. tuned ones."""
        unknown = sorted(set(values) - set(PARAMETER_NAMES))
        if unknown:
            raise ValueError(f"unknown noise parameter(s) {unknown}; known: {list(PARAMETER_NAMES)}")
        with torch.no_grad():
            for name, v in values.items():
                getattr(self, f"raw_{name}").fill_(self._raw(name, v))

    @property
    def tuned(self) -> tuple[str, ...]:
        """The names that receive gradients."""
        return tuple(n for n in PARAMETER_NAMES if getattr(self, f"raw_{n}").requires_grad)

    def config_values(self) -> dict[str, float]:
        """The current values as :class:`~torchmotion.online.OnlineConfig` fields (``process_noise`` per sample):
        ``config.replace(**p.config_values())`` builds a predictor that starts at them."""
        out = self.values()
        out["process_noise"] = float(self.process_noise_per_sample.detach())
        return out

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v:.4g}" for k, v in self.values().items()) + f", tuned={list(self.tuned)}"
