"""Probabilistic PCA motion model (paper III-A-2; Tipping & Bishop 1999; Aertbelien & De Schutter 2014).

On the ``N``-sample phase grid ``s_k = k / (N - 1)`` a demonstration, flattened time-major to ``y in R^{ND}``, is

.. math::

    y = W x + \\bar b + \\varepsilon,\\qquad x \\sim \\mathcal N(0, I_m),\\;
    \\varepsilon \\sim \\mathcal N(0, \\sigma^2 I).

Closed form (complete data): with the eigenvalues ``lambda_j`` of the ML sample covariance (from an SVD of the
centred ``n x ND`` data, since ``n << ND``), ``sigma^2 = (tr C - sum_{j<=m} lambda_j) / (ND - m)`` (mean of the
discarded eigenvalues over all ``ND - m`` discarded directions) and ``W = U_m (Lambda_m - sigma^2 I)^{1/2}``.
EM (also with a mask of missing samples) treats ``[x; 1]`` as the latent so ``W`` and ``b`` are updated jointly;
each iteration cannot decrease the likelihood and, on complete data, it converges to the closed form.
Between grid points ``H(s)``, ``b(s)`` are natural cubic splines (or linear interpolation) through the grid
rows of ``W`` and ``b``; their phase derivatives come from the same splines.

>>> demos = torch.randn(12, 20, 2, dtype=torch.float64).cumsum(1)
>>> model = PPCA(n_latent=3).fit(demos, torch.full((12,), 2.0), ("hip", "knee"), rate=100.0)
>>> model.mean(torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)).shape
torch.Size([3, 2])
"""

from __future__ import annotations

import math
from typing import Any

import torch

from torchmotion.functional.gaussian import psd_safe_cholesky
from torchmotion.functional.interpolation import cubic_spline_evaluate, linear_interpolate, natural_cubic_spline
from torchmotion.models._ppoly import SplineTable
from torchmotion.models._validation import validate_training_data
from torchmotion.models.base import TrajectoryModel

__all__ = ["PPCA", "ppca_closed_form", "ppca_em"]


def ppca_closed_form(Y: torch.Tensor, m: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ML PPCA of complete data. Shape: ``Y`` ``(n, P)``; returns ``W (P, m)``, ``b (P,)``, ``sigma2 ()``."""
    n, P = Y.shape
    b = Y.mean(0)
    Xc = Y - b
    _, S, Vh = torch.linalg.svd(Xc, full_matrices=False)
    lam = S**2 / n
    total = (Xc**2).sum() / n
    sigma2 = (total - lam[:m].sum()) / (P - m)
    if not bool(lam[m - 1] > sigma2) or not bool(sigma2 > 0):
        raise ValueError(
            f"PPCA.fit: the demonstrations span fewer than {m + 1} directions (eigenvalues {lam[: m + 1].tolist()}); "
            "lower n_latent or add demonstrations"
        )
    W = Vh[:m].mT * (lam[:m] - sigma2).sqrt()
    return W, b, sigma2


def _em_step(Y, O, W, b, sigma2):
    """One EM iteration for PPCA with missing entries; returns new (W, b, sigma2) and the log-likelihood before."""
    n, P = Y.shape
    m = W.shape[1]
    Of = O.to(Y.dtype)
    eye = torch.eye(m, dtype=Y.dtype)
    G = torch.einsum("np,pa,pb->nab", Of, W, W)
    M = sigma2 * eye + G
    Lm = psd_safe_cholesky(M)
    r = Of * (Y - b)
    Wr = r @ W  # (n, m)
    Ex = torch.cholesky_solve(Wr.unsqueeze(-1), Lm).squeeze(-1)
    Minv = torch.cholesky_inverse(Lm)
    # log N(y_o; b_o, W_o W_o^T + s2 I) = -1/2 [n_o log 2pi + (n_o - m) log s2 + log|M| + (|r|^2 - r^T W M^-1 W^T r)/s2]
    n_o = Of.sum(-1)
    logdet_M = 2.0 * Lm.diagonal(dim1=-2, dim2=-1).log().sum(-1)
    quad = ((r * r).sum(-1) - (Wr * Ex).sum(-1)) / sigma2
    ll = -0.5 * (n_o * math.log(2 * math.pi) + (n_o - m) * sigma2.log() + logdet_M + quad).sum()
    Exx = sigma2 * Minv + Ex.unsqueeze(-1) * Ex.unsqueeze(-2)
    ones = torch.ones(n, 1, dtype=Y.dtype)
    Ext = torch.cat([Ex, ones], -1)  # (n, m+1)
    Exxt = torch.cat([torch.cat([Exx, Ex.unsqueeze(-1)], -1), Ext.unsqueeze(-2)], -2)  # (n, m+1, m+1)
    A = torch.einsum("np,nab->pab", Of, Exxt)
    Yz = Of * Y
    c = Yz.mT @ Ext  # (P, m+1)
    Wt = torch.linalg.solve(A, c.unsqueeze(-1)).squeeze(-1)
    err = (Yz * Y).sum() - 2.0 * (Wt * c).sum() + torch.einsum("pa,pab,pb->", Wt, A, Wt)
    sigma2_new = err / Of.sum()
    # Parameter expansion (PX-EM, Liu, Rubin & Wu 1998): the expanded model lets x ~ N(mu_x, S_x); its M-step
    # gives mu_x, S_x as the posterior moments, and folding them back (b += W mu_x, W <- W chol S_x) leaves the
    # likelihood unchanged. This removes EM's slow drift of the latent mean against b when b is learned jointly.
    mu_x = Ex.mean(0)
    S_x = Exx.mean(0) - mu_x.unsqueeze(-1) * mu_x.unsqueeze(-2)
    W_new = Wt[:, :m]
    b_new = Wt[:, m] + W_new @ mu_x
    W_new = W_new @ psd_safe_cholesky(S_x)
    return W_new, b_new, sigma2_new, ll


def ppca_em(
    Y: torch.Tensor,
    m: int,
    mask: torch.Tensor | None = None,
    iterations: int = 1000,
    tolerance: float = 1e-10,
    seed: int = 0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, list[float]]:
    """EM for PPCA (Tipping & Bishop 1999, section 3.2) with optional missing entries (``mask`` False).

    Starts from a random ``W`` (seeded), so that reaching the closed form is evidence, not an echo. Stops when
    the relative log-likelihood gain falls below ``tolerance``.

    Shape:
        ``Y``, ``mask`` ``(n, P)``; returns ``W (P, m)`` (orthogonal columns, by decreasing norm), ``b (P,)``,
        ``sigma2 ()`` and the log-likelihood after each iteration's E-step.
    """
    n, P = Y.shape
    O = torch.ones_like(Y, dtype=torch.bool) if mask is None else mask
    Of = O.to(Y.dtype)
    b = (Of * Y).sum(0) / Of.sum(0)
    var = ((Of * (Y - b) ** 2).sum(0) / Of.sum(0)).mean()
    g = torch.Generator().manual_seed(seed)
    W = torch.randn(P, m, generator=g, dtype=Y.dtype) * (var / m).sqrt()
    sigma2 = var.clone()
    history: list[float] = []
    for _ in range(iterations):
        W, b, sigma2, ll = _em_step(Y, O, W, b, sigma2)
        history.append(float(ll))
        if len(history) > 2 and abs(history[-1] - history[-2]) < tolerance * abs(history[-1]):
            break
    history.append(float(_em_step(Y, O, W, b, sigma2)[3]))
    U, S, _ = torch.linalg.svd(W, full_matrices=False)  # rotate to principal axes: W W^T is what is identified
    return U * S, b, sigma2, history


class PPCA(TrajectoryModel):
    """PPCA trajectory model with ``m`` latent variables, prior ``N(0, I)`` and noise ``sigma^2 I``.

    Args:
        n_latent: ``m`` (5 in the paper).
        interpolation: ``"cubic"`` (natural cubic spline, default) or ``"linear"`` between grid samples.
        em_iterations, em_tolerance, seed: EM controls (``method="em"``).

    Shape:
        ``basis(s)`` with ``s`` ``(*S)`` returns ``(*S, D, m)``, ``(*S, D)``.
    """

    def __init__(
        self,
        n_latent: int = 5,
        interpolation: str = "cubic",
        em_iterations: int = 1000,
        em_tolerance: float = 1e-10,
        seed: int = 0,
    ) -> None:
        super().__init__()
        if n_latent < 1:
            raise ValueError(f"PPCA: n_latent must be >= 1, got {n_latent}")
        if interpolation not in ("cubic", "linear"):
            raise ValueError(f"PPCA: interpolation must be 'cubic' or 'linear', got {interpolation!r}")
        self.n_latent_config = int(n_latent)
        self.interpolation = interpolation
        self.em_iterations = int(em_iterations)
        self.em_tolerance = float(em_tolerance)
        self.seed = int(seed)
        self.log_likelihood_history_: list[float] = []
        self.register_buffer("knots", torch.zeros(0))
        self.register_buffer("table", torch.zeros(0, 0))
        self.register_buffer("second", torch.zeros(0, 0))

    def config(self) -> dict[str, Any]:
        return {
            "n_latent": self.n_latent_config,
            "interpolation": self.interpolation,
            "em_iterations": self.em_iterations,
            "em_tolerance": self.em_tolerance,
            "seed": self.seed,
        }

    def fit(self, demos, durations, joint_names, rate, method: str = "closed_form", mask=None) -> "PPCA":
        """Fit on aligned demonstrations.

        Args:
            demos: ``(n, N, D)`` on the phase grid ``k / (N - 1)``. durations: raw durations (s), ``T_nom`` is
            their mean. joint_names: ``D`` names. rate: Hz. method: ``"closed_form"`` or ``"em"``.
            mask: ``(n, N, D)`` bool, True where observed (EM only; NaN allowed where False).

        Returns:
            ``self``.
        """
        m = self.n_latent_config
        demos, durations, joint_names, rate, mask = validate_training_data(
            "PPCA", demos, durations, joint_names, rate, mask, min_demos=m + 2,
            why_min=f" for n_latent={m} (n_latent + 2, so that noise is left over)",
        )
        if method not in ("closed_form", "em"):
            raise ValueError(f"PPCA.fit: method must be 'closed_form' or 'em', got {method!r}")
        if mask is not None and method != "em":
            raise ValueError("PPCA.fit: the closed form cannot handle missing samples; use method='em' with mask")
        n, N, D = demos.shape
        if N * D <= m:
            raise ValueError(f"PPCA.fit: N*D = {N * D} values per demonstration cannot carry n_latent={m}")
        Y = demos.reshape(n, N * D).double()
        if method == "closed_form":
            W, b, sigma2 = ppca_closed_form(Y, m)
            self.log_likelihood_history_ = []
        else:
            W, b, sigma2, self.log_likelihood_history_ = ppca_em(
                Y, m, None if mask is None else mask.reshape(n, N * D), self.em_iterations, self.em_tolerance,
                self.seed,
            )
        dtype = demos.dtype
        table = torch.cat([b.reshape(N, D), W.reshape(N, D * m)], -1)
        knots = torch.linspace(0, 1, N, dtype=torch.float64)
        self.knots = knots.to(dtype)
        self.table = table.to(dtype)
        self.second = natural_cubic_spline(knots, table).to(dtype)
        self.prior_mean = torch.zeros(m, dtype=dtype)
        self.prior_covariance = torch.eye(m, dtype=dtype)
        self.noise_covariance = sigma2.expand(D).to(dtype).clone()
        self.noise_scale = torch.tensor(1.0, dtype=dtype)
        self.duration = durations.mean().to(dtype)
        self.joint_names, self.rate = joint_names, rate
        self._fit_options = {"method": method}
        return self

    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        # the table holds b (D columns) then W (D * m columns) at N knots
        N = int(self.knots.shape[0]) if self.knots.dim() == 1 else -1
        m = self.n_latent_config
        width = self.n_joints * (1 + m)
        return {**super()._state_shapes(), "prior_mean": (m,), "prior_covariance": (m, m), "knots": (max(N, 2),), "table": (N, width), "second": (N, width)}

    def _spline_table(self) -> SplineTable | None:
        """The tables in per-interval power form (fewer ops per evaluation), rebuilt when a buffer changes.

        ``None`` while the tables take gradients (a cached conversion would hold a stale graph).
        """
        table, second = self.table, self.second
        if table.requires_grad or second.requires_grad:
            return None
        knots = self.knots
        # the cache holds the tensors themselves (compared by identity and in-place version), so a buffer
        # replaced by load or fit, or edited in place, is never mistaken for the cached one
        key = (self.interpolation, table, table._version, second, second._version, knots, knots._version)
        cached = self.__dict__.get("_spline_cache")
        if cached is None or len(cached[0]) != len(key) or any(a is not b if torch.is_tensor(a) else a != b
                                                               for a, b in zip(cached[0], key)):
            spline = SplineTable(knots, table, second if self.interpolation == "cubic" else None)
            self.__dict__["_spline_cache"] = cached = (key, spline)
        return cached[1]

    def _basis(self, s: torch.Tensor, derivative: bool):
        s = s.to(self.table.dtype)
        spline = self._spline_table()
        if spline is not None:
            val, dval = spline.evaluate(s, derivative)
        elif self.interpolation == "cubic":
            val, dval = cubic_spline_evaluate(self.knots, self.table, self.second, s, derivative)
        else:
            val, dval = linear_interpolate(self.knots, self.table, s, derivative)
        D = self.n_joints
        split = lambda v: (v[..., D:].reshape(*v.shape[:-1], D, -1), v[..., :D])  # noqa: E731
        H, b = split(val)
        if not derivative:
            return H, b
        dH, db = split(dval)
        return H, b, dH, db
