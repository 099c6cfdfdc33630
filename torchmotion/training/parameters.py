"""The tunable noise parameters of the online pipeline, as constrained ``nn.Parameter`` s.

Every value is positive and spans orders of magnitude (``Q`` is tiny, ``R`` scale near one), so each is stored as
the logarithm of its value (``raw_<name>``) and read through a property, ``value = exp(raw)``. A gradient step on
the raw value is then a *relative* change of the value, the same for all of them, which is what Adam needs to move
``Q = 1e-4`` and ``R scale = 1`` at one learning rate.

This module is plain PyTorch (no Lightning) so that :mod:`torchmotion._cli.export` can read tuned values back.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import torch
from torch import nn

__all__ = ["HAND_SET", "NoiseValues", "NoiseParameters"]


@dataclass(frozen=True)
class NoiseValues:
    """Plain values of the noise parameters (no autograd), as they travel in configs and exported files.

    Attributes:
        q: process noise variance ``Q`` of the phase-speed IEKF (``(1/s)^2`` per step).
        p0: initial variance of the phase speed (the study's 0.0038691).
        r_scale: multiplier of the IEKF measurement noise ``R = r_scale * sigma_avg^2 I``.
        rho_cond: standard deviation of the conditioning process noise, ``rho_cond^2 I_m`` (study: sqrt(0.001)).
        gamma: soft-DTW smoothing of the differentiable onset (degrees^2 per sample pair).
        obs_noise_scale: multiplier of each model's observation noise ``Sigma_y`` in intent, conditioning and
            prediction.
    """

    q: float = 1e-4
    p0: float = 0.0038691
    r_scale: float = 1.0
    rho_cond: float = math.sqrt(0.001)
    gamma: float = 10.0
    obs_noise_scale: float = 1.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"noise parameter {f.name!r} must be a finite positive number, got {value!r}")

    def to_dict(self) -> dict[str, float]:
        return {k: float(v) for k, v in asdict(self).items()}


#: The study's hand-set values (paper section IV: ``P0 = 0.0038691``, ``rho_cond^2 = 0.001``, ``R = sigma_avg^2 I``).
#: ``Q`` was "set according to [24]" without a number; 1e-4 is this project's default (OnlineConfig's, when set).
HAND_SET = NoiseValues()

NAMES: tuple[str, ...] = tuple(f.name for f in fields(NoiseValues))


class NoiseParameters(nn.Module):
    """Log-parameterised positive noise parameters; only the names in ``tune`` receive gradients.

    Args:
        initial: starting values (default: the study's hand-set values).
        tune: names to learn; the others stay fixed at ``initial`` (stored as raw parameters with
            ``requires_grad=False`` so that checkpoints hold all of them).

    Example:
        >>> p = NoiseParameters(tune=("q", "rho_cond"))
        >>> round(float(p.p0), 7)
        0.0038691
        >>> sorted(n for n, t in p.named_parameters() if t.requires_grad)
        ['raw_q', 'raw_rho_cond']
    """

    def __init__(self, initial: NoiseValues = HAND_SET, tune: tuple[str, ...] | list[str] = NAMES) -> None:
        super().__init__()
        unknown = sorted(set(tune) - set(NAMES))
        if unknown:
            raise ValueError(f"unknown noise parameter(s) {unknown} in 'tune'; known: {list(NAMES)}")
        self.tuned = tuple(n for n in NAMES if n in tune)
        for name in NAMES:
            raw = torch.tensor(math.log(getattr(initial, name)), dtype=torch.float64)
            self.register_parameter(f"raw_{name}", nn.Parameter(raw, requires_grad=name in self.tuned))

    def value(self, name: str) -> torch.Tensor:
        """The positive value of parameter ``name`` (a 0-d float64 tensor in the graph)."""
        return getattr(self, f"raw_{name}").exp()

    q = property(lambda self: self.value("q"))
    p0 = property(lambda self: self.value("p0"))
    r_scale = property(lambda self: self.value("r_scale"))
    rho_cond = property(lambda self: self.value("rho_cond"))
    gamma = property(lambda self: self.value("gamma"))
    obs_noise_scale = property(lambda self: self.value("obs_noise_scale"))

    def values(self) -> NoiseValues:
        """Detached plain values, e.g. for logging or export."""
        return NoiseValues(**{name: float(self.value(name).detach()) for name in NAMES})

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v:.4g}" for k, v in self.values().to_dict().items()) + f", tuned={list(self.tuned)}"
