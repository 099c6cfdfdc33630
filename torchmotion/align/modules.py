"""``nn.Module`` twins of the DTW functions: configuration (and a learnable gamma) stored, maths in functional."""

from __future__ import annotations

import math

import torch
from torch import nn

from torchmotion.functional.soft_dtw import SoftOnset, soft_dtw, soft_dtw_onset

__all__ = ["SoftDTW"]


class SoftDTW(nn.Module):
    """Soft-DTW cost (and expected onset) with a positive, optionally learnable temperature.

    The temperature is stored raw, ``gamma = softplus(raw_gamma)``; with ``learn_gamma=False`` it is a
    buffer and the hand-written backward of :func:`~torchmotion.functional.soft_dtw.soft_dtw` is used,
    with ``learn_gamma=True`` a parameter and autograd of the row recursion.

    Args:
        gamma: initial temperature (> 0).
        step_pattern, open_begin, open_end, along: as for :func:`~torchmotion.functional.soft_dtw.soft_dtw`.
        learn_gamma: make gamma an ``nn.Parameter``.

    Shape:
        query ``(*B, Tq, D)``, reference ``(*B, Tr, D)`` -> ``(*B,)``.

    >>> m = SoftDTW(gamma=0.5, open_begin=True, open_end=True)
    >>> m(torch.randn(4, 10, 2), torch.randn(4, 20, 2)).shape
    torch.Size([4])
    """

    def __init__(self, gamma: float = 1.0, step_pattern: str = "symmetric2", open_begin: bool = False,
                 open_end: bool = False, along: str | tuple[str, str] = "query", learn_gamma: bool = False) -> None:
        super().__init__()
        if not gamma > 0:
            raise ValueError(f"gamma must be positive; got {gamma}")
        raw = torch.tensor(gamma + math.log(-math.expm1(-gamma)), dtype=torch.float64)  # softplus^-1
        if learn_gamma:
            self.raw_gamma = nn.Parameter(raw)
        else:
            self.register_buffer("raw_gamma", raw)
        self.learn_gamma = learn_gamma
        self.step_pattern, self.open_begin, self.open_end, self.along = step_pattern, open_begin, open_end, along

    @property
    def gamma(self) -> torch.Tensor:
        return nn.functional.softplus(self.raw_gamma)

    def _gamma_arg(self):
        return self.gamma if self.learn_gamma else float(self.gamma.detach())

    def forward(self, query: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        return soft_dtw(query, reference, self._gamma_arg(), self.step_pattern, self.open_begin, self.open_end,
                        self.along)

    def onset(self, query: torch.Tensor, reference: torch.Tensor) -> SoftOnset:
        """Start-index distribution and expected onset (start always free along the begin axis)."""
        return soft_dtw_onset(query, reference, self._gamma_arg(), self.step_pattern, self.open_end, self.along)

    def extra_repr(self) -> str:
        return (f"gamma={float(self.gamma.detach()):.4g}, step_pattern={self.step_pattern!r}, open_begin={self.open_begin}, "
                f"open_end={self.open_end}, along={self.along!r}, learn_gamma={self.learn_gamma}")
