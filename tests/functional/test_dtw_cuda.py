"""DTW and soft-DTW on a CUDA device agree with the CPU (skipped without a GPU)."""

from __future__ import annotations

import pytest
import torch

from torchmotion.functional.dtw import dtw
from torchmotion.functional.soft_dtw import soft_dtw, soft_dtw_onset

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")


@pytest.mark.parametrize("batch", [1, 40])  # row solver, anti-diagonal solver
@pytest.mark.parametrize("pattern", ["symmetric2", "symmetric1", "asymmetric"])
def test_dtw_cuda_equals_cpu(batch, pattern):
    q = torch.randn(batch, 12, 3, dtype=torch.float64)
    r = torch.randn(batch, 20, 3, dtype=torch.float64)
    for along in ["query", "reference", ("query", "reference")]:
        cpu = dtw(q, r, pattern, True, True, along)
        gpu = dtw(q.cuda(), r.cuda(), pattern, True, True, along)
        torch.testing.assert_close(gpu.end_costs.cpu(), cpu.end_costs)
        assert torch.equal(gpu.end_starts.cpu(), cpu.end_starts)


@pytest.mark.parametrize("pattern", ["symmetric2", "symmetric1"])
def test_soft_dtw_cuda_equals_cpu(pattern):
    q = torch.randn(8, 10, 2, dtype=torch.float64, requires_grad=True)
    r = torch.randn(8, 16, 2, dtype=torch.float64)
    qc = q.detach().cuda().requires_grad_(True)
    cpu = soft_dtw(q, r, 0.5, pattern, True, True)
    gpu = soft_dtw(qc, r.cuda(), 0.5, pattern, True, True)
    torch.testing.assert_close(gpu.cpu(), cpu)
    (g_cpu,) = torch.autograd.grad(cpu.sum(), q)
    (g_gpu,) = torch.autograd.grad(gpu.sum(), qc)
    torch.testing.assert_close(g_gpu.cpu(), g_cpu)
    torch.testing.assert_close(soft_dtw_onset(qc, r.cuda(), 0.5).probabilities.cpu(),
                               soft_dtw_onset(q.detach(), r, 0.5).probabilities)
