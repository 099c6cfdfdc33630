"""StackedModels' ProMP fast path (Kronecker-basis conditioning, fused phase check) against the general path."""

from __future__ import annotations

import pytest
import torch

from tests.models._data import JOINTS2, synthetic_demos
from torchmotion.functional.conditioning import condition
from torchmotion.models import MotionDatabase


def _stacked(dtype=torch.float64, n_basis=6):
    data = {}
    for i, name in enumerate(("squat", "stoop", "lift")):
        Y, dur = synthetic_demos(n=10, N=25, seed=i, dtype=dtype)
        data[name] = (Y + 5 * i, dur.to(dtype))
    return MotionDatabase.from_aligned(data, model="promp", joint_names=JOINTS2, rate=100.0,
                                       n_basis=n_basis).stacked()


def _general(st, s, y, process_noise=0.0, mu=None, Sigma=None, noise=None):
    """The dense-H path every other database takes: basis, then functional.condition."""
    H, b = st.basis(s)
    mu = st.prior_mean if mu is None else mu
    Sigma = st.prior_covariance if Sigma is None else Sigma
    noise = st.noise_covariance if noise is None else noise
    return condition(mu, Sigma, H, b, noise, y.unsqueeze(-3), process_noise)


@pytest.mark.parametrize("T", [1, 3, 10])  # joint form (T*D = 2, 6 < m = 12), information form (20 >= 12)
def test_promp_fast_path_equals_the_general_path(T):
    st = _stacked()
    assert st._mode == "promp"
    g = torch.Generator().manual_seed(T)
    s = torch.rand(4, 3, T, generator=g, dtype=torch.float64)
    y = torch.randn(4, T, 2, generator=g, dtype=torch.float64) * 5 + 20
    mu = st.prior_mean + torch.randn(4, 3, 12, generator=g, dtype=torch.float64)
    cases = [((), {}),  # the database's prior: cached tables
             ((1e-3,), {}),  # process noise: the tables do not apply
             ((), {"prior_mean": mu}),
             ((1e-3,), {"prior_mean": mu, "prior_covariance": 2 * st.prior_covariance}),
             ((), {"noise": 3 * st.noise_covariance})]
    for args, kw in cases:
        got = st.condition(s, y, *args, **kw)
        want = _general(st, s, y, *args, mu=kw.get("prior_mean"), Sigma=kw.get("prior_covariance"),
                        noise=kw.get("noise"))
        for g_, w_ in zip(got, want):
            torch.testing.assert_close(g_, w_, rtol=1e-10, atol=1e-9)
    # one stream and one model at a time: the same numbers (batch consistency)
    full = st.condition(s, y)
    one = st.condition(s[1:2], y[1:2])
    for a, b in zip(full, one):
        torch.testing.assert_close(a[1:2], b, rtol=1e-12, atol=1e-12)


def test_promp_fast_path_checks_phases_like_check_phase():
    st = _stacked()
    y = torch.full((1, 2), 20.0, dtype=torch.float64)
    for bad in (1.5, -0.01, float("nan")):
        s = torch.full((3, 1), 0.5, dtype=torch.float64)
        s[1, 0] = bad
        with pytest.raises(ValueError, match=r"\[0, 1\]"):
            st.condition(s, y)
    with pytest.raises(ValueError, match="floating-point"):
        st.condition(torch.ones(3, 1, dtype=torch.long), y)
    with pytest.raises(ValueError, match="M=3"):
        st.condition(torch.rand(2, 1, dtype=torch.float64), y)
    # round-off outside [0, 1] is clamped, as check_phase does
    s = torch.tensor([[1.0 + 1e-9], [-1e-9], [0.3]], dtype=torch.float64)
    for a, b in zip(st.condition(s, y), st.condition(s.clamp(0.0, 1.0), y)):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_promp_fast_path_float32():
    st32, st64 = _stacked(torch.float32), _stacked(torch.float64)
    s = torch.tensor([[0.2, 0.5], [0.3, 0.6], [0.1, 0.9]], dtype=torch.float32)
    y = torch.tensor([[20.0, 30.0], [25.0, 31.0]], dtype=torch.float32)
    got = st32.condition(s, y)
    want = st64.condition(s.double(), y.double())
    assert all(t.dtype == torch.float32 for t in got)
    for g_, w_ in zip(got, want):
        torch.testing.assert_close(g_.double(), w_, rtol=1e-3, atol=1e-3)


def test_promp_log_prob_fast_path_equals_the_general_path():
    """StackedModels.log_prob of ProMPs with more scalars than latents (Kronecker Woodbury form) against
    functional.linear_gaussian_log_prob on the dense basis; fewer scalars and a noise override keep the latter."""
    from torchmotion.functional.gaussian import linear_gaussian_log_prob

    st = _stacked()
    g = torch.Generator().manual_seed(3)
    for B, T in ((5, 8), (2, 4)):  # T*D = 16 > m = 12; 8 <= 12
        s = torch.rand(B, 3, T, generator=g, dtype=torch.float64)
        y = torch.randn(B, T, 2, generator=g, dtype=torch.float64) * 5 + 20
        H, b = st.basis(s)
        for noise in (None, 2 * st.noise_covariance):
            want = linear_gaussian_log_prob(y.unsqueeze(-3), H, b, st.prior_mean, st.prior_covariance,
                                            st.noise_covariance if noise is None else noise)
            torch.testing.assert_close(st.log_prob(y, s, noise), want, rtol=1e-10, atol=1e-8)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        st.log_prob(y, s + 1.0)
