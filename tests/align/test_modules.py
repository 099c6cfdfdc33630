"""SoftDTW module: same values as the function, learnable gamma receives a gradient."""

from __future__ import annotations

import torch

from torchmotion.align.modules import SoftDTW
from torchmotion.functional.soft_dtw import soft_dtw, soft_dtw_onset


def test_module_equals_function_and_gamma_learns():
    q = torch.randn(3, 8, 2, dtype=torch.float64)
    r = torch.randn(3, 12, 2, dtype=torch.float64)
    fixed = SoftDTW(0.7, open_begin=True, open_end=True)
    torch.testing.assert_close(float(fixed.gamma), 0.7)
    torch.testing.assert_close(fixed(q, r), soft_dtw(q, r, 0.7, open_begin=True, open_end=True))
    assert not list(fixed.parameters())
    learn = SoftDTW(0.7, open_begin=True, open_end=True, learn_gamma=True)
    cost = learn(q, r)
    torch.testing.assert_close(cost, fixed(q, r))
    cost.sum().backward()
    assert learn.raw_gamma.grad is not None and torch.isfinite(learn.raw_gamma.grad)
    on = learn.onset(q, r)
    torch.testing.assert_close(on.expected.detach(), soft_dtw_onset(q, r, 0.7, "symmetric2", True, "query").expected)
    assert "gamma=0.7" in repr(learn)
