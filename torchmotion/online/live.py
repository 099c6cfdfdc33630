"""A stateful wrapper around :class:`MotionPredictor` for one live stream (e.g. inside a 100 Hz controller)."""

from __future__ import annotations

import torch
from torch import Tensor

from torchmotion.online.predictor import MotionPredictor, check_sample_dtype
from torchmotion.online.state import PredictorState, StepOutput

__all__ = ["LiveMotionPredictor"]


def _check_seconds(t: Tensor, where: str) -> None:
    if t.dtype == torch.bool or t.is_complex():
        raise TypeError(f"{where} expects real times ahead in seconds, got dtype {t.dtype}")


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
        sample = self._as_input(sample, "LiveMotionPredictor.push")
        if sample.dim() != 1:
            raise ValueError(f"LiveMotionPredictor.push expects one sample of shape (D,), got {tuple(sample.shape)}")
        with torch.inference_mode():
            out, self.state = self.predictor.step(sample[None], self.state)
        return StepOutput(*(t[0] for t in out))

    def _as_input(self, value, where: str, check=check_sample_dtype) -> Tensor:
        """``value`` (a tensor, a NumPy array, a number or a list of them) as a tensor of the predictor's dtype on
        its device, so that a GPU predictor is fed without a host tensor per call and a float64 one is not fed
        floats rounded to float32 on the way (``torch.as_tensor([10.1])`` is float32). Bool or complex values
        raise ``TypeError`` (see :func:`check_sample_dtype`)."""
        like = self.predictor.tables.prior_mean
        if isinstance(value, Tensor):
            check(value, where)
            return value.to(device=like.device, dtype=like.dtype)
        inferred = torch.as_tensor(value)  # (a NumPy array keeps its dtype; Python numbers give the default one)
        check(inferred, where)
        if inferred.is_floating_point() and inferred.dtype != like.dtype and not hasattr(value, "dtype"):
            # Python floats are float64: convert them once, at the predictor's dtype
            return torch.as_tensor(value, dtype=like.dtype, device=like.device)
        return inferred.to(device=like.device, dtype=like.dtype)

    @property
    def active(self) -> bool:
        return bool(self.state.active[0])

    def predict(self, ahead: Tensor):
        """Distribution of the coming trajectory ``ahead`` seconds after the last sample (see ``MotionPredictor.predict``)."""
        with torch.inference_mode():
            return self.predictor.predict(self.state, self._as_input(ahead, "LiveMotionPredictor.predict",
                                                                            _check_seconds)[None])
