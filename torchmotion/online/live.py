"""A stateful wrapper around :class:`MotionPredictor` for one live stream (e.g. inside a 100 Hz controller)."""

from __future__ import annotations

import torch
from torch import Tensor

from torchmotion.online.predictor import MotionPredictor, check_sample_dtype
from torchmotion.online.state import PredictorState, StepOutput

__all__ = ["LiveMotionPredictor"]


class LiveMotionPredictor:
    """Feed samples one at a time; keeps the (constant-size) state of a single stream.

    Args:
        predictor: the batched predictor to drive (its parameters are used as they are; no gradients: each push
            runs under ``torch.inference_mode``, as a controller would, ~20 % cheaper than ``no_grad``).

    >>> # live = LiveMotionPredictor(predictor); out = live.push(torch.tensor([10.0, 5.0]))  # doctest: +SKIP
    """

    def __init__(self, predictor: MotionPredictor) -> None:
        self.predictor = predictor
        self.state: PredictorState = predictor.initial_state(1)

    def reset(self) -> None:
        """Forget everything (back to idle at sample 0)."""
        self.state = self.predictor.initial_state(1)

    def push(self, sample: Tensor) -> StepOutput:
        """Consume one sample ``(D,)``; returns the step's output with the batch axis removed.

        A sample with the wrong number of joints raises ``ValueError``, a bool or complex one ``TypeError``; either
        leaves the state untouched.
        """
        sample = torch.as_tensor(sample)
        check_sample_dtype(sample, "LiveMotionPredictor.push")
        if sample.dim() != 1:
            raise ValueError(f"LiveMotionPredictor.push expects one sample of shape (D,), got {tuple(sample.shape)}")
        with torch.inference_mode():
            out, self.state = self.predictor.step(sample[None], self.state)
        return StepOutput(*(t[0] for t in out))

    @property
    def active(self) -> bool:
        return bool(self.state.active[0])

    def predict(self, ahead: Tensor):
        """Distribution of the coming trajectory ``ahead`` seconds after the last sample (see ``MotionPredictor.predict``)."""
        with torch.inference_mode():
            return self.predictor.predict(self.state, torch.as_tensor(ahead)[None])
