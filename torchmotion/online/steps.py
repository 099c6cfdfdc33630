"""The per-sample stages after the onset: phase speed, intent, conditioning schedule, prediction.

Each is a pure function of explicit tensors (the predictor's tables, parameters and state fields) over a
batch of streams; masks say which streams take part, and nothing is updated in place.
"""

from __future__ import annotations

import torch
from torch import Tensor

from torchmotion.functional._constants import cached, row_starts
from torchmotion.functional.conditioning import condition
from torchmotion.functional.intent import evenly_spread, factor_log_prob, intent_log_posterior
from torchmotion.functional.mhe import mhe_phase_speed
from torchmotion.functional.phase_filter import iekf_phase_update
from torchmotion.functional.phase_filter_table import iekf_phase_update_table
from torchmotion.online.config import OnlineConfig
from torchmotion.online.tables import ModelTables

__all__ = ["mean_function", "estimate_phase", "estimate_intent", "spread_table", "read_buffer", "condition_on",
           "condition_pairs", "predict_at"]


def mean_function(tables: ModelTables, selected: Tensor | None = None, mu: Tensor | None = None):
    """``s (*B, M) -> (m(s), m'(s))`` of every model; the selected model uses its conditioned ``mu``.

    ``m_sel(s) = m_prior(s) + H(s) (mu - mu_prior)`` (exact for a linear-Gaussian model).
    """
    D = tables.n_joints
    if selected is None:
        # with the slopes of the interpolants: the IEKF takes Newton steps (see iekf_phase_update)
        return tables.interp_mean_slopes
    delta = (mu - tables.prior_mean[selected]).unsqueeze(-1)  # (B, m, 1)
    onehot = torch.nn.functional.one_hot(selected, tables.n_models).to(mu.dtype).unsqueeze(-1)  # (B, M, 1)

    def fn(s: Tensor):
        md = tables.interp_mean(s)
        lead = s.shape[:-2]  # extra leading axes (MHE horizon) before (B, M)
        s_sel = s.gather(-1, selected.expand(*lead, -1).unsqueeze(-1))[..., 0]
        H, _, dH, _ = tables.interp_basis(s_sel, selected, derivative=True)
        corr = torch.cat([(H @ delta)[..., 0], (dH @ delta)[..., 0]], -1)  # (..., B, 2D)
        md = md + onehot * corr.unsqueeze(-2)
        return md[..., :D], md[..., D:]
    return fn


def read_buffer(buffer: Tensor, buffer_clock: Tensor, index: Tensor,
                streams: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Samples and their input indices at count indices ``index`` (B, L) -> (B, L, D), (B, L).

    ``streams``: the buffer row of each of the B rows of ``index`` (a subset of the streams read from the whole
    buffer, without gathering it first).
    """
    C, D = buffer.shape[1], buffer.shape[-1]
    slot = torch.remainder(index, C)
    if streams is None and buffer.shape[0] > 1:  # every stream: row b of the flattened (B * C) buffer from b C
        slot = slot + row_starts(buffer.shape[0], C, slot.device).view(-1, *([1] * (slot.dim() - 1)))
    elif streams is not None:  # rows of the flattened (B * C) buffer
        slot = slot + (streams * C).view(-1, *([1] * (slot.dim() - 1)))
    # one row embedding of the flat buffer (a gather with an expanded index took ~8x longer for 1,000 streams);
    # the clock by take for few indices (two ops fewer), by an index_select of the flat clock for many (several
    # times faster)
    if slot.numel() < 256:
        return torch.nn.functional.embedding(slot, buffer.view(-1, D)), buffer_clock.take(slot)
    flat = slot.reshape(-1)
    if (D * buffer.element_size() == 8 and buffer.storage_offset() * buffer.element_size() % 8 == 0
            and not buffer.requires_grad and not torch.jit.is_tracing()):  # (TorchScript: no view as another dtype)
        # a sample of 8 bytes (two float32 joints) as one int64: a 1-D index_select moves the same bits in ~40 %
        # of the embedding's time (30,000 rows: 90 -> 35 us)
        samples = buffer.view(-1, D).view(torch.int64).view(-1).index_select(0, flat).view(buffer.dtype)
        samples = samples.view(*slot.shape, D)
    else:
        samples = torch.nn.functional.embedding(slot, buffer.view(-1, D))
    return samples, buffer_clock.reshape(-1).index_select(0, flat).view(slot.shape)


def estimate_phase(
    tables: ModelTables, config: OnlineConfig, speed: Tensor, variance: Tensor, elapsed: Tensor, y: Tensor,
    mean_fn, process_noise: Tensor, noise_var: Tensor, buffer: Tensor, buffer_clock: Tensor, count: Tensor,
    onset: Tensor, onset_clock: Tensor, streams: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """New ``(speed, variance)`` per model: one IEKF update, or the MHE over the last ``mhe_horizon`` samples.

    ``mean_fn`` None: the models' prior means from the tables (the IEKF then finds its fixed point directly in
    the piecewise-linear table, :func:`iekf_phase_update_table`).
    """
    if config.phase in ("iekf", "iekf_paper"):
        if mean_fn is None:
            out = iekf_phase_update_table(speed, variance, elapsed, y, tables.mean, tables.grid_offset,
                                          tables.duration, noise_var, process_noise, max_iter=config.iekf_max_iter,
                                          scan=tables.mean_scan, with_phase=False)
        else:
            out = iekf_phase_update(speed, variance, elapsed, y, mean_fn, tables.duration, noise_var, process_noise,
                                    tol=config.iekf_tol, max_iter=config.iekf_max_iter)
        return out.speed, out.variance
    mean_fn = mean_function(tables) if mean_fn is None else mean_fn
    L = config.mhe_horizon
    index = (count - 1).unsqueeze(-1) - torch.arange(L - 1, -1, -1, device=count.device)
    mask = index >= torch.ceil(onset).long().unsqueeze(-1)
    obs, clk = read_buffer(buffer, buffer_clock, index.clamp_min(0), streams)
    t = ((clk - onset_clock.unsqueeze(-1)).to(y.dtype) / tables.rate).clamp_min(0.0)
    # MHE wants (L, B, M) phases: move the horizon to the front as an extra batch axis.
    def fn(s: Tensor):  # s (B, L, M)
        m, dm = mean_fn(s.transpose(0, 1))[:2]
        return m.transpose(0, 1), dm.transpose(0, 1)
    prior_var = variance + process_noise
    v = mhe_phase_speed(t, obs, mask, fn, tables.duration, noise_var, speed, prior_var)
    return v, prior_var


def estimate_intent(
    tables: ModelTables, config: OnlineConfig, speed: Tensor, buffer: Tensor, buffer_clock: Tensor,
    count: Tensor, onset: Tensor, onset_clock: Tensor, spread: Tensor | None = None, streams: Tensor | None = None,
) -> Tensor:
    """``log p(a | y_obs)`` from at most ``max_intent_obs`` samples spread evenly since the onset.

    ``spread``: optional table of :func:`evenly_spread` by span, ``[index - first | mask]`` (C, 2L) (see
    :func:`spread_table`; one gather instead of ~20 ops). ``streams``: see :func:`read_buffer`.
    """
    C = buffer.shape[1]
    last = count - 1
    first = torch.maximum(torch.ceil(onset).long(), count - C).clamp_max(last)  # count - C = last - C + 1
    if spread is None:
        index, keep = evenly_spread(first, last, config.max_intent_obs)
    else:
        L = spread.shape[-1] // 2
        rows = torch.nn.functional.embedding(last - first, spread)
        index, keep = first.unsqueeze(-1) + rows[..., :L], rows[..., L:]
    keepf = keep.to(speed.dtype).unsqueeze(1)  # (B, 1, L), 1.0 or 0.0
    obs, clk = read_buffer(buffer, buffer_clock, index, streams)
    # (B, L) samples since the onset: a difference of absolute indices in onset_clock's dtype (float64 in the
    # state: exact), then the models' dtype
    dt = (clk - onset_clock.unsqueeze(-1)).to(speed.dtype)
    A = tables.interp_intent_factor(speed, dt, keepf)  # R^-1/2 [W | -m] (B, M, L, D, m + 1), zero where masked
    # + R^-1/2 y in the residual column (a view of the tensor made just above: in place, nothing saved needs it);
    # R^-1/2 laid out per sample (M, L, D), so that the product runs along whole rows (a broadcast over the samples
    # makes the inner loop D long: 1.5x the time)
    rs = tables.noise_rsqrt_column
    if A.shape[0] > 1:
        rs = rs.expand(-1, A.shape[2], -1).contiguous()
    A.select(-1, -1).addcmul_((obs * keepf.mT).unsqueeze(1), rs)
    ll = factor_log_prob(A, keepf.sum(-1), tables.noise_log_norm)
    return intent_log_posterior(ll, tables.log_prior)


def spread_table(capacity: int, n_max: int, device=None) -> Tensor:
    """:func:`evenly_spread` of ``[0, span]`` for every span below ``capacity``: ``[index | mask]`` (C, 2 n_max) long."""
    span = torch.arange(capacity, device=device)
    index, mask = evenly_spread(torch.zeros_like(span), span, n_max)
    return torch.cat([index, mask.long()], -1)


def condition_on(
    tables: ModelTables, mu: Tensor, Sigma: Tensor, phase: Tensor, y: Tensor, rho_sq: Tensor, mask: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """One Kalman conditioning of every model (process noise ``rho^2 I``, Joseph form, NIS) where ``mask``.

    Shape:
        mu: (B, M, m); Sigma: (B, M, m, m); phase: (B, M); y: (B, M, D) (or (B, D)); mask: (B, M).
    """
    H, b = tables.interp_basis(phase, tables.model_index)  # (B, M, D, m), (B, M, D)
    if y.dim() == 2:
        y = y.unsqueeze(1).expand(-1, tables.n_models, -1)
    # a (1,)-shaped process noise keeps condition() from reading a (trainable) scalar back to Python
    q = rho_sq.reshape(1) if torch.is_tensor(rho_sq) else rho_sq
    # (B, M) as one batch axis: condition()'s products are then plain bmm (no broadcasting matmul: ~15 ops fewer)
    B, M, m = mu.shape
    D = b.shape[-1]
    noise = tables.noise if B == 1 else tables.noise.repeat(B, 1)
    mu_n, Sigma_n, nis = condition(mu.reshape(B * M, m), Sigma.reshape(B * M, m, m), H.reshape(B * M, 1, D, m),
                                   b.reshape(B * M, 1, D), noise, y.reshape(B * M, 1, D), q)
    return (torch.where(mask[..., None], mu_n.view(B, M, m), mu),
            torch.where(mask[..., None, None], Sigma_n.view(B, M, m, m), Sigma),
            torch.where(mask, nis.view(B, M), fills(nis.dtype, nis.device)[0]))


def fills(dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """0-dim NaN (``dtype``) and -1 (long), made once: ``torch.where`` with them costs one op, with a Python scalar
    two (its scalar_tensor)."""
    return cached(("fills", dtype, device), lambda: (torch.tensor(float("nan"), dtype=dtype, device=device),
                                                      torch.tensor(-1, dtype=torch.long, device=device)))


def condition_pairs(
    tables: ModelTables, mu: Tensor, Sigma: Tensor, phase: Tensor, y: Tensor, rho_sq: Tensor, model: Tensor,
) -> tuple[Tensor, Tensor, Tensor]:
    """:func:`condition_on` for a list of (stream, model) pairs (the few that need it in a large batch).

    Shape:
        mu: (n, m); Sigma: (n, m, m); phase: (n,); y: (n, D); model: (n,) long -> (n, m), (n, m, m), (n,).
    """
    H, b = tables.interp_basis(phase, model)  # (n, D, m), (n, D)
    q = rho_sq.reshape(1) if torch.is_tensor(rho_sq) else rho_sq
    return condition(mu, Sigma, H.unsqueeze(-3), b.unsqueeze(-2), tables.noise[model], y.unsqueeze(-2), q)


def predict_at(tables: ModelTables, mu: Tensor, Sigma: Tensor, selected: Tensor, phase: Tensor):
    """Mean and variance per joint of the conditioned selected model at phases ``phase`` (B, *S).

    Returns:
        ``(mean, var)`` (B, *S, D).
    """
    one = phase.dim() == 1  # one phase per stream: no views to broadcast
    sel = selected if one else selected.view(-1, *([1] * (phase.dim() - 1)))
    H, b = tables.interp_basis(phase, sel)  # (B, *S, D, m), (B, *S, D)
    B, m = mu.shape
    Hf = H if one else H.reshape(B, -1, m)  # (B, S*D, m): batched matrix products without broadcasting
    mean = torch.bmm(Hf, mu.unsqueeze(-1)).view(b.shape) + b
    noise = torch.nn.functional.embedding(selected, tables.noise)
    quad = (torch.bmm(Hf, Sigma) * Hf).sum(-1)
    var = quad + noise if one else quad.view(b.shape) + noise.view(-1, *([1] * (phase.dim() - 1)), tables.n_joints)
    return mean, var
