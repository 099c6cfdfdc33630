"""Phase-grid tables of a motion database for the predictor's hot path.

Evaluating ``H(s)`` and ``b(s)`` through the models (splines, Gaussian bases) costs tens of small ops per
call; the predictor evaluates them several times per sample. The tables hold ``H, b`` and the exact phase
derivatives ``H', b'`` of every model on a fine grid (``grid_size`` points, default 1001) and interpolate
linearly: one gather and one fused multiply-add. The interpolation error is ``O(h^2 f'')`` with
``h = 1/(G-1)``, checked against exact evaluation in tests/online/test_tables.py.

All models are padded to a common latent size ``m`` (zero columns of ``H``, unit prior variance on the
padding: it never couples to an observation).
"""

from __future__ import annotations

import math
import sys
from typing import Sequence

import torch
from torch import Tensor, nn

from torchmotion.functional.gaussian import psd_safe_cholesky
from torchmotion.functional.phase_belief import marginal_table
from torchmotion.functional.phase_filter_table import scan_table

__all__ = ["ModelTables", "database_models"]

_LITTLE_ENDIAN = sys.byteorder == "little"
_PAIR = (1 << 32) + 1  # k -> the int32 pair (k, k + 1) of one int64: k + (k + 1) 2^32 = k (2^32 + 1) + 2^32


def database_models(database) -> tuple[list, list[str], Tensor]:
    """``(models, names, log_prior)`` of a ``MotionDatabase`` or a plain sequence of models."""
    if hasattr(database, "models"):
        models = list(database.models)
        names = list(getattr(database, "names", [f"model{i}" for i in range(len(models))]))
        log_prior = getattr(database, "log_prior", None)
    else:
        models = list(database)
        names = [getattr(m, "label", None) or f"model{i}" for i, m in enumerate(models)]
        log_prior = None
    if not models:
        raise ValueError("the motion database holds no models")
    if log_prior is None:
        log_prior = torch.full((len(models),), -torch.log(torch.tensor(float(len(models)))).item())
    return models, names, torch.as_tensor(log_prior).detach()


def _check_compatible(models: Sequence, names: Sequence[str]) -> tuple[tuple[str, ...], float]:
    joints = tuple(models[0].joint_names)
    rate = float(models[0].rate)
    for name, model in zip(names, models):
        if tuple(model.joint_names) != joints:
            raise ValueError(
                f"database models have different joint sets: {names[0]!r} has {list(joints)}, "
                f"{name!r} has {list(model.joint_names)}"
            )
        if abs(float(model.rate) - rate) > 1e-9 * max(1.0, rate):
            raise ValueError(
                f"database models have different sampling rates: {names[0]!r} {rate} Hz, {name!r} {model.rate} Hz"
            )
        if not bool(torch.isfinite(torch.as_tensor(model.duration))) or float(model.duration) <= 0:
            raise ValueError(f"model {name!r} has no valid nominal duration (got {float(model.duration)})")
    return joints, rate


class ModelTables(nn.Module):
    """Tables of ``M`` models on a phase grid, and their interpolation.

    Buffers:
        hb: ``[H | b | H' | b']`` flattened per grid point, with the forward difference to the next point
            appended (so one gather gives both interpolation ends) ``(M*G, 2F)``.
        mean: prior mean trajectory and its derivative ``[m | m']`` likewise ``(M*G, 4D)`` (the IEKF's table).
        mean_slopes: ``mean`` with the slopes ``dm/ds, dm'/ds`` of both interpolants appended ``(M*G, 6D)``.
        mean_scan: ``[m' | -m' . m | -k | e]`` per grid point, padded and then reversed so that every search
            window is one block of rows ``(2 (M + 2) G, D + 3)`` (the IEKF's search, ``scan_table``).
        intent_factor: per joint ``R^-1/2 [H L | -(H mu + b)]`` per grid point (no slopes; each model's last
            point twice) ``(M*(G+1), D(m + 1))`` (intent; ``noise_rsqrt_column`` ``(M, 1, D)`` the ``R^-1/2``;
            ``intent_pairs``, ``intent_pair_base``, ``grid_per_sample`` constants of its interpolation).
        prior_mean ``(M, m)``, prior_covariance ``(M, m, m)``, prior_scale_tril ``(M, m, m)``,
        noise ``(M, D)`` (``Sigma_y``), duration ``(M,)``, sigma_avg ``(M,)``, log_prior ``(M,)``,
        reference ``(M, N, D)`` (means at the stream rate over ``T_nom``; with ``reference_lag`` L,
        each less the mean L samples before, or the first before L), reference_mask ``(M, N)``;
        per-call constants of the hot path (not saved): ``sigma_avg_sq``, ``noise_log_norm``, ``model_index``.
    """

    def __init__(self, database, grid_size: int = 1001, dtype: torch.dtype | None = None,
                 reference_lag: int = 0) -> None:
        super().__init__()
        models, names, log_prior = database_models(database)
        self.names = names
        self.joint_names, self.rate = _check_compatible(models, names)
        dtype = dtype or models[0].prior_mean.dtype
        M, G, D = len(models), int(grid_size), len(self.joint_names)
        self.n_models, self.grid_size, self.n_joints = M, G, D
        m = max(int(model.prior_mean.shape[-1]) for model in models)
        self.n_latent = m
        grid = torch.linspace(0.0, 1.0, G, dtype=models[0].prior_mean.dtype)
        H = torch.zeros(M, G, D, m, dtype=dtype)
        dH = torch.zeros_like(H)
        b = torch.zeros(M, G, D, dtype=dtype)
        db = torch.zeros_like(b)
        mu = torch.zeros(M, m, dtype=dtype)
        cov = torch.eye(m, dtype=dtype).repeat(M, 1, 1)
        with torch.no_grad():
            for i, model in enumerate(models):
                k = int(model.prior_mean.shape[-1])
                Hi, bi = model.basis(grid)
                dHi, dbi = model.basis_derivative(grid)
                H[i, :, :, :k], b[i], dH[i, :, :, :k], db[i] = Hi, bi, dHi, dbi
                mu[i, :k] = model.prior_mean
                cov[i, :k, :k] = model.prior_covariance
            noise = torch.stack([torch.as_tensor(model.observation_noise).to(dtype) for model in models])
            duration = torch.stack([torch.as_tensor(model.duration).to(dtype) for model in models])
            sigma_avg = torch.stack([torch.as_tensor(model.sigma_avg()).to(dtype) for model in models])
        F = D * m
        values = torch.cat([H.reshape(M, G, F), b, dH.reshape(M, G, F), db], -1)
        mean = torch.cat([(H @ mu[:, None, :, None])[..., 0] + b, (dH @ mu[:, None, :, None])[..., 0] + db], -1)
        self.register_buffer("hb", self._with_slopes(values))
        # first row of each model's tables (model a's rows are a * G ... a * G + G - 1)
        self.register_buffer("grid_offset", torch.arange(M) * G, persistent=False)
        self.register_buffer("mean", self._with_slopes(mean))
        # the IEKF's Newton steps also need the exact slope of the interpolated m and m' in each cell (per unit s)
        self.register_buffer("mean_slopes", torch.cat([self.mean, self.mean[:, 2 * D:] * (G - 1)], -1),
                             persistent=False)
        # the IEKF's search for its fixed point: F at a grid node is one product with [m' | -m' . m | -k]
        self.register_buffer("mean_scan", scan_table(self.mean, M), persistent=False)
        # for the intent: H L, the prior's Woodbury factor (Sigma_x = L L^T)
        scale_tril = psd_safe_cholesky(cov)
        HL = H @ scale_tril[:, None]  # (M, G, D, m)
        # the phase belief's per-joint marginal of eq. 4, m_d(s) and (H Sigma_x H^T)_dd + noise_d, on the same grid
        quad = (HL * HL).sum(-1)  # (M, G, D)
        marginal_var = quad + noise[:, None, :]
        self.register_buffer("belief_table", marginal_table(mean[..., :D], marginal_var), persistent=False)
        # what the noise-dependent tables are rebuilt from (set_noise_scale)
        self.register_buffer("base_noise", noise.clone(), persistent=False)  # (own storage: no buffer sharing)
        self.register_buffer("_belief_quad", quad, persistent=False)
        self.register_buffer("_belief_mean", mean[..., :D], persistent=False)
        # the spread between demonstrations per joint, in the data's units: the thresholds' scale (OnlineConfig.q_spread)
        self.register_buffer("joint_spread", marginal_var.sqrt().mean((0, 1)), persistent=False)
        # the database's range per joint: its means' extremes widened by three spreads (the stream units check)
        self.register_buffer("joint_range", torch.stack([mean[..., :D].amin((0, 1)) - 3 * self.joint_spread,
                                                         mean[..., :D].amax((0, 1)) + 3 * self.joint_spread]),
                             persistent=False)
        # the intent's hot path: per joint d, R_d^-1/2 [(H L)_d | -m_d], the rows of the factor R^-1/2 [W | y - m]
        # but for y (one interpolation gives it whole: no concatenation). Each model's last grid point twice (G + 1
        # rows: the cell of x = G - 1 needs no clamp).
        rs = noise.rsqrt()
        unscaled = torch.cat([HL, -mean[..., :D, None]], -1)  # (M, G, D, m + 1)
        self.register_buffer("_intent_unscaled", unscaled, persistent=False)
        self.register_buffer("intent_factor", self._intent_factor(unscaled, rs), persistent=False)
        self.register_buffer("noise_rsqrt_column", rs[:, None, :], persistent=False)  # (M, 1, D)
        # the rows k, k + 1 of each model's cell k
        pairs = torch.arange(M)[:, None, None] * (G + 1) + torch.arange(2)  # (M, 1, 2)
        self.register_buffer("intent_pairs", pairs, persistent=False)
        self.register_buffer("intent_pair_base", pairs[..., 0] * _PAIR + (1 << 32), persistent=False)  # (M, 1)
        self.register_buffer("prior_mean", mu)
        self.register_buffer("prior_covariance", cov)
        self.register_buffer("prior_scale_tril", scale_tril)
        self.register_buffer("noise", noise)
        self.register_buffer("noise_log_norm", noise.log().sum(-1) + D * math.log(2.0 * math.pi), persistent=False)
        self.register_buffer("duration", duration)
        self.register_buffer("sigma_avg", sigma_avg)
        self.register_buffer("sigma_avg_sq", sigma_avg**2, persistent=False)
        # per-call constants of the intent, made once
        self.register_buffer("grid_per_sample", (G - 1) / (duration * self.rate), persistent=False)  # dx/(v dt)
        self.register_buffer("duration_samples", duration * self.rate, persistent=False)  # T_nom in samples
        self.register_buffer("model_index", torch.arange(M), persistent=False)
        self.register_buffer("log_prior", log_prior.to(dtype))
        # DTW references: each model's prior mean sampled at the stream rate over its nominal duration.
        lengths = [int(round(float(T) * self.rate)) + 1 for T in duration]
        N = max(lengths)
        ref = torch.zeros(M, N, D, dtype=dtype)
        ref_mask = torch.zeros(M, N, dtype=torch.bool)
        with torch.no_grad():
            for i, n in enumerate(lengths):
                s = torch.linspace(0.0, 1.0, n, dtype=dtype)
                ref[i, :n] = self.interp_mean(s[:, None].expand(n, M))[:, i, :D]
                if reference_lag:  # displacement over the last reference_lag samples (OnlineConfig.onset_posture)
                    ref[i, :n] -= ref[i, (torch.arange(n) - reference_lag).clamp_min(0)].clone()
                ref_mask[i, :n] = True
        self.register_buffer("reference", ref)
        self.register_buffer("reference_mask", ref_mask)

    @staticmethod
    def _intent_factor(unscaled: Tensor, rs: Tensor) -> Tensor:
        M, G, D, m1 = unscaled.shape
        factor = unscaled * rs[:, None, :, None]
        return torch.cat([factor, factor[:, -1:]], 1).reshape(M * (G + 1), D * m1)

    def set_noise_scale(self, scale: Tensor | float) -> None:
        """Rebuild every table that holds ``Sigma_y`` (``noise``, its log-norm and ``R^-1/2``, the intent's factor,
        the belief's marginal table) for ``Sigma_y = scale * base_noise``, differentiably in ``scale``: under
        autograd the tables become part of the graph (the tuning objective calls it once per forward, through
        :meth:`MotionPredictor.refresh`). The onset thresholds' ``joint_spread`` stays at the fitted noise (a
        structural setting, not a noise parameter).
        """
        noise = self.base_noise * scale
        rs = noise.rsqrt()
        D = self.n_joints
        self.noise = noise
        self.noise_log_norm = noise.log().sum(-1) + D * math.log(2.0 * math.pi)
        self.noise_rsqrt_column = rs[:, None, :]
        self.intent_factor = self._intent_factor(self._intent_unscaled, rs)
        self.belief_table = marginal_table(self._belief_mean, self._belief_quad + noise[:, None, :])

    @staticmethod
    def _with_slopes(values: Tensor) -> Tensor:
        M, G, Fv = values.shape
        slope = torch.cat([values[:, 1:] - values[:, :-1], torch.zeros_like(values[:, :1])], 1)
        return torch.cat([values, slope], -1).reshape(M * G, 2 * Fv)

    def _interp(self, table: Tensor, s: Tensor, model: Tensor | None) -> Tensor:
        """Linear interpolation of ``table`` at ``s`` for model ``model`` (every model along the last axis
        of ``s`` when None): one ``index_select`` of both ends and one ``addcmul`` (few ops: hot path)."""
        G = self.grid_size
        x = s.clamp(0.0, 1.0) * (G - 1)
        i0 = x.long().clamp_(max=G - 2)  # floor: x >= 0
        w = (x - i0).unsqueeze(-1)
        offset = self.grid_offset if model is None else model * G  # first row of each model
        rows = torch.nn.functional.embedding(i0 + offset, table)
        half = table.shape[-1] // 2
        return torch.addcmul(rows[..., :half], w, rows[..., half:])

    def interp_mean_slopes(self, s: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """``m(s)``, ``m'(s)`` of every model at its own phase (as :meth:`interp_mean`) and the exact slopes
        ``dm/ds``, ``dm'/ds`` of these piecewise-linear interpolants (the IEKF's Newton steps).

        Shape:
            s: (*B, M) -> four (*B, M, D).
        """
        G, D = self.grid_size, self.n_joints
        x = s.clamp(0.0, 1.0) * (G - 1)
        i0 = x.long().clamp_(max=G - 2)
        rows = torch.nn.functional.embedding(i0 + self.grid_offset, self.mean_slopes)
        md = torch.addcmul(rows[..., : 2 * D], (x - i0).unsqueeze(-1), rows[..., 2 * D : 4 * D])
        return md[..., :D], md[..., D:], rows[..., 4 * D : 5 * D], rows[..., 5 * D :]

    def interp_mean(self, s: Tensor) -> Tensor:
        """Prior mean ``m(s)`` and ``m'(s)`` of every model at its own phase.

        Shape:
            s: (*B, M) -> (*B, M, 2D) as ``[m | m']``.
        """
        return self._interp(self.mean, s, None)

    def interp_intent_factor(self, speed: Tensor, dt: Tensor, keep: Tensor) -> Tensor:
        """``R^-1/2 [H(s) L | -m(s)]`` of every model at the phases ``s = v dt / (rate T)`` of samples ``dt``
        samples after the onset, zero where not ``keep``: the factor ``R^-1/2 [W | y - m]`` of
        :func:`~torchmotion.functional.intent.factor_log_prob` once ``R^-1/2 y`` is added to its last column.

        Shape:
            speed: (*B, M); dt: (*B, L); keep: (*B, 1, L), 1.0 or 0.0 -> (*B, M, L, D, m + 1).
        """
        G = self.grid_size
        # grid coordinate x = s (G - 1), clamped as s to [0, 1]
        x = ((speed * self.grid_per_sample).unsqueeze(-1) * dt.unsqueeze(-2)).clamp(0.0, G - 1)
        # (1 - w) f_k + w f_{k+1} as one embedding_bag of the cell's two rows: no (2x wider) gathered rows in
        # memory, one output (the gathered rows were 6 MB of fresh memory per call at ~700 streams); masked
        # samples get the weights [0, 0]
        wk = x.frac() * keep
        if x.shape[0] == 1:
            weights = torch.stack([keep - wk, wk], -1)
        else:  # many streams: both halves written into one tensor (the stack's interleaving took 2.5x as long)
            weights = wk.new_empty(*wk.shape, 2)
            weights[..., 0], weights[..., 1] = keep - wk, wk
        k = x.long()
        if _LITTLE_ENDIAN and not torch.jit.is_tracing():  # (TorchScript has no view as another dtype)
            # the rows (k, k + 1) as one int64 read as two int32 (low word first): half the index memory, no
            # broadcast over a trailing pair axis, and the bag's int32 path (measured 2x faster)
            rows = torch.add(self.intent_pair_base, k, alpha=_PAIR).view(torch.int32)
        else:
            rows = k.unsqueeze(-1) + self.intent_pairs
        out = torch.nn.functional.embedding_bag(rows.view(-1, 2), self.intent_factor,
                                                per_sample_weights=weights.view(-1, 2), mode="sum")
        return out.view(*x.shape, self.n_joints, self.n_latent + 1)

    def interp_basis(self, s: Tensor, model: Tensor, derivative: bool = False):
        """``H(s), b(s)`` (and ``H'(s), b'(s)``) of model ``model`` (broadcast with ``s``).

        Shape:
            s: (*S); model: broadcastable to (*S), long -> H (*S, D, m), b (*S, D) [, dH, db].
        """
        D, m = self.n_joints, self.n_latent
        F = D * m
        out = self._interp(self.hb, s, model)
        H, b = out[..., :F].unflatten(-1, (D, m)), out[..., F : F + D]
        if not derivative:
            return H, b
        return H, b, out[..., F + D : 2 * F + D].unflatten(-1, (D, m)), out[..., 2 * F + D :]
