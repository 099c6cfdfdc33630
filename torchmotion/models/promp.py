"""Probabilistic Movement Primitive (Paraschos et al. 2013/2018) as a linear-Gaussian trajectory model.

Basis: ``K`` normalised Gaussian functions per joint over phase, centres ``c_k = k / (K - 1)``,

.. math::

    \\phi_k(s) = \\frac{\\exp(-(s - c_k)^2 / 2h)}{\\sum_j \\exp(-(s - c_j)^2 / 2h)},\\qquad
    h = \\frac{1}{8 K^2 \\ln(1 / 0.7)}\\;\\text{(default width)},

the same convention as movement-primitives (neighbouring bases overlap at 0.7 of their peak at ``1/(2K)``;
for ``K = 20``, ``sqrt(h) = 0.0296`` against a spacing of ``0.0526``), which keeps golden files comparable.
``H(s)`` is block diagonal, ``H[d, d K + k] = phi_k(s)`` (weights joint-major), ``b = 0``. The derivative is
analytic: ``phi' = phi (a' - sum_j phi_j a_j')`` with ``a_k = -(s - c_k)^2 / 2h``.

Fitting: ``"closed_form"`` = ridge regression per demonstration and joint, then the ML Gaussian of the weights
(``Sigma_w = S + eps I``, ``eps = covariance_jitter * mean(diag S)``: with fewer demonstrations than weights the
ML covariance is singular); ``noise_covariance`` = per-joint mean squared residual (known to be overconfident:
see :meth:`calibrate_noise`). ``"em"`` maximises the marginal likelihood of the demonstrations over
``(mu_w, Sigma_w, Sigma_y)`` with the weights latent (accepts a mask of missing samples); its ``Sigma_w`` step
is the exact MAP step for a prior ``exp(-n eps tr(Sigma_w^{-1}) / 2)``, so the tracked objective is monotone.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from torchmotion.functional.gaussian import psd_safe_cholesky
from torchmotion.models._validation import validate_training_data
from torchmotion.models.base import TrajectoryModel

__all__ = ["ProMP", "promp_basis", "basis_from_differences", "default_width"]


def default_width(n_basis: int) -> float:
    """Variance ``h`` of each Gaussian basis: ``1 / (8 K^2 ln(1/0.7))``."""
    return 1.0 / (8.0 * n_basis**2 * math.log(1.0 / 0.7))


def promp_basis(
    s: torch.Tensor, centers: torch.Tensor, width: torch.Tensor | float, derivative: bool = False,
    shift: bool = True,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Normalised Gaussian bases and their phase derivative (softmax form: no underflow).

    ``shift=False`` skips subtracting the largest exponent; only safe where :func:`shift_free` holds (centres
    evenly over [0, 1] and phases in [0, 1]), which :class:`ProMP` checks once.

    Shape:
        ``s`` ``(*S)``, ``centers`` ``(K,)``; returns ``(*S, K)`` twice (derivative ``None`` unless asked).
    """
    return basis_from_differences(s.unsqueeze(-1) - centers, width, derivative, shift)


def basis_from_differences(
    diff: torch.Tensor, width: torch.Tensor | float, derivative: bool = False, shift: bool = True
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """:func:`promp_basis` from ``diff = s[..., None] - centers`` (callers that also check phases on ``diff``).

    Shape:
        ``diff`` ``(*S, K)``; returns ``(*S, K)`` twice (derivative ``None`` unless asked).
    """
    a = diff * diff * (-0.5 / width)
    # exp(a - max) / sum by hand: torch.softmax is ~10x slower on small float64 tensors, and this runs at 100 Hz.
    # Clamped at -200 (exp(-200) ~ 1e-87, nothing next to the largest term, which is 1): far-away bases otherwise
    # hit libm's slow path for huge negative arguments.
    if not shift:
        e = a.clamp_min(-200.0).exp()
    else:
        e = (a - a.amax(-1, keepdim=True)).clamp_min(-200.0).exp()
    phi = e / e.sum(-1, keepdim=True)
    if not derivative:
        return phi, None
    da = diff * (-1.0 / width)
    dphi = phi * (da - (phi * da).sum(-1, keepdim=True))
    return phi, dphi


def shift_free(K: int, width: float) -> bool:
    """Whether ``K`` centres evenly over [0, 1] keep the largest ``exp(a)`` of any phase in [0, 1] above exp(-20).

    The nearest centre is at most half a spacing away, so the largest term is at least
    ``exp(-(spacing / 2)^2 / 2h)`` (0.68 for the default width): the max shift changes nothing but rounding.
    """
    return K >= 2 and (0.5 / (K - 1)) ** 2 * (0.5 / width) < 20.0


def _block(phi: torch.Tensor, D: int) -> torch.Tensor:
    """(*S, K) -> block-diagonal H (*S, D, D*K): ``H[..., d, d K + k] = phi_k`` (one broadcast product)."""
    K = phi.shape[-1]
    eye = torch.eye(D, dtype=phi.dtype, device=phi.device).unsqueeze(-1)  # (D, D, 1)
    return (phi.unsqueeze(-2).unsqueeze(-2) * eye).reshape(*phi.shape[:-1], D, D * K)


class ProMP(TrajectoryModel):
    """ProMP trajectory model with ``K`` bases per joint (``m = D K``).

    Args:
        n_basis: ``K`` (20 in the paper). width: basis variance ``h`` (default :func:`default_width`).
        ridge: ridge coefficient of the per-demonstration regressions.
        covariance_jitter: relative ``eps`` added to the weight covariance (see module doc).
        min_noise: floor of the fitted noise variances (deg^2).
        em_iterations, em_tolerance: EM controls.

    Shape:
        ``basis(s)`` with ``s`` ``(*S)`` returns ``(*S, D, D*K)``, ``(*S, D)``.
    """

    def __init__(
        self,
        n_basis: int = 20,
        width: float | None = None,
        ridge: float = 1e-6,
        covariance_jitter: float = 1e-5,
        min_noise: float = 1e-6,
        em_iterations: int = 200,
        em_tolerance: float = 1e-9,
    ) -> None:
        super().__init__()
        if n_basis < 2:
            raise ValueError(f"ProMP: n_basis must be >= 2, got {n_basis}")
        self.n_basis = int(n_basis)
        self.width = float(default_width(n_basis) if width is None else width)
        if not self.width > 0:
            raise ValueError(f"ProMP: width must be positive, got {width}")
        self.ridge, self.covariance_jitter, self.min_noise = float(ridge), float(covariance_jitter), float(min_noise)
        self.em_iterations, self.em_tolerance = int(em_iterations), float(em_tolerance)
        self.log_likelihood_history_: list[float] = []
        self.weights_: torch.Tensor | None = None
        self.register_buffer("centers", torch.linspace(0, 1, self.n_basis))

    def config(self) -> dict[str, Any]:
        return {
            "n_basis": self.n_basis,
            "width": self.width,
            "ridge": self.ridge,
            "covariance_jitter": self.covariance_jitter,
            "min_noise": self.min_noise,
            "em_iterations": self.em_iterations,
            "em_tolerance": self.em_tolerance,
        }

    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        # m = D K: one weight per joint and basis
        K, D = self.n_basis, self.n_joints
        return {**super()._state_shapes(), "centers": (K,), "prior_mean": (D * K,), "prior_covariance": (D * K, D * K)}

    def _basis(self, s: torch.Tensor, derivative: bool):
        s = s.to(self.centers.dtype)
        # centres are linspace(0, 1, K) and phases validated in [0, 1]: the max shift is needless if shift_free
        phi, dphi = promp_basis(s, self.centers, self.width, derivative, shift=not shift_free(self.n_basis, self.width))
        D = self.n_joints
        H = _block(phi, D)
        b = torch.zeros(*s.shape, D, dtype=s.dtype, device=s.device)
        if not derivative:
            return H, b
        return H, b, _block(dphi, D), torch.zeros_like(b)

    def fit(self, demos, durations, joint_names, rate, method: str = "closed_form", mask=None) -> "ProMP":
        """Fit on aligned demonstrations ``(n, N, D)`` on the phase grid ``k / (N - 1)``.

        Args:
            demos, durations, joint_names, rate: as :meth:`PPCA.fit`. method: ``"closed_form"`` or ``"em"``.
            mask: ``(n, N, D)`` bool, True where observed (EM only).

        Returns:
            ``self``.
        """
        demos, durations, joint_names, rate, mask = validate_training_data(
            "ProMP", demos, durations, joint_names, rate, mask, min_demos=2
        )
        if method not in ("closed_form", "em"):
            raise ValueError(f"ProMP.fit: method must be 'closed_form' or 'em', got {method!r}")
        if mask is not None and method != "em":
            raise ValueError("ProMP.fit: the closed form cannot handle missing samples; use method='em' with mask")
        n, N, D = demos.shape
        K = self.n_basis
        dtype = demos.dtype
        Y = demos.double()
        O = torch.ones_like(Y) if mask is None else mask.double()
        centers = torch.linspace(0, 1, K, dtype=torch.float64)
        grid = torch.linspace(0, 1, N, dtype=torch.float64)
        Phi, _ = promp_basis(grid, centers, self.width)  # (N, K)
        # Ridge regression per demonstration and joint (masked normal equations; exact ridge when complete).
        ridge = self.ridge * torch.eye(K, dtype=torch.float64)
        if mask is None:  # one shared normal matrix
            G = Phi.mT @ Phi + ridge
        else:
            G = torch.einsum("ntd,tk,tl->ndkl", O, Phi, Phi) + ridge
        rhs = torch.einsum("ntd,tk->ndk", O * Y, Phi)
        w = torch.cholesky_solve(rhs.unsqueeze(-1), torch.linalg.cholesky(G)).squeeze(-1)  # (n, D, K)
        weights = w.reshape(n, D * K)
        resid = O * (Y - torch.einsum("tk,ndk->ntd", Phi, w))
        noise = ((resid**2).sum((0, 1)) / O.sum((0, 1))).clamp_min(self.min_noise)
        mu = weights.mean(0)
        S = (weights - mu).mT @ (weights - mu) / n
        eps = self.covariance_jitter * S.diagonal().mean().clamp_min(torch.finfo(torch.float64).tiny)
        Sigma = S + eps * torch.eye(D * K, dtype=torch.float64)
        self.log_likelihood_history_ = []
        if method == "em":
            mu, Sigma, noise = self._em(Y, O, Phi, mu, Sigma, noise, eps)
        self.weights_ = weights.to(dtype)
        self.centers = centers.to(dtype)
        self.prior_mean = mu.to(dtype)
        self.prior_covariance = Sigma.to(dtype)
        self.noise_covariance = noise.to(dtype)
        self.noise_scale = torch.tensor(1.0, dtype=dtype)
        self.duration = durations.mean().to(dtype)
        self.joint_names, self.rate = joint_names, rate
        self._fit_options = {"method": method}
        return self

    def _em(self, Y, O, Phi, mu, Sigma, noise, eps):
        """EM over (mu_w, Sigma_w, per-joint noise), weights latent. Phi (N, K) on the grid, O (n, N, D).

        Uses the block structure of H (joint d only sees weights d K .. d K + K - 1): every product with H is a
        product with Phi per joint, never with the dense (N D x D K) matrix.
        """
        n, N, D = Y.shape
        K = Phi.shape[-1]
        m = D * K
        eye = torch.eye(m, dtype=Y.dtype)
        complete = bool((O == 1).all())
        n_o = O.sum((1, 2))
        history = self.log_likelihood_history_
        PhiT = Phi.mT
        for it in range(self.em_iterations + 1):
            L = psd_safe_cholesky(Sigma)
            Oi = O / noise  # R^-1 on observed entries, zero where missing
            # G_i = H_o^T R^-1 H_o, block diagonal over joints; one shared matrix when nothing is missing.
            G = torch.zeros((1 if complete else n), m, m, dtype=Y.dtype)
            for d in range(D):
                w_d = Oi[:1, :, d] if complete else Oi[:, :, d]
                G[:, d * K:(d + 1) * K, d * K:(d + 1) * K] = (PhiT * w_d.unsqueeze(-2)) @ Phi
            C = eye + L.mT @ G @ L
            Lc = torch.linalg.cholesky(C)
            r = O * (Y - (Phi @ mu.reshape(D, K).mT))  # (n, N, D)
            u = ((r * Oi).mT @ Phi).reshape(n, m)  # H^T R^-1 r, joint-major
            Lu = L.mT @ u.unsqueeze(-1)
            z = torch.linalg.solve_triangular(Lc, Lu, upper=False)  # C^-1/2 L^T u
            V = L @ torch.cholesky_inverse(Lc) @ L.mT  # posterior covariance (shared or per demo)
            Ew = mu + (V @ u.unsqueeze(-1)).squeeze(-1)
            logdet = 2.0 * Lc.diagonal(dim1=-2, dim2=-1).log().sum(-1) + (O * noise.log()).sum((1, 2))
            maha = (r * r * Oi).sum((1, 2)) - (z.squeeze(-1) ** 2).sum(-1)
            ll = -0.5 * (maha + logdet + n_o * math.log(2 * math.pi)).sum()
            penalty = 0.5 * n * eps * torch.cholesky_inverse(L).diagonal().sum()
            history.append(float(ll - penalty))
            if it == self.em_iterations or (
                len(history) > 2 and abs(history[-1] - history[-2]) < self.em_tolerance * abs(history[-1])
            ):
                break
            mu = Ew.mean(0)
            dev = Ew - mu
            Vbar = V[0] if complete else V.mean(0)
            Sigma = Vbar + dev.mT @ dev / n + eps * eye
            Sigma = 0.5 * (Sigma + Sigma.mT)
            fit = Phi @ Ew.reshape(n, D, K).mT  # (n, N, D)
            # diag(H V H^T) at (t, d) = Phi_t V_dd Phi_t^T with V_dd the K x K block of joint d
            hvh = torch.stack([((Phi @ V[:, d * K:(d + 1) * K, d * K:(d + 1) * K]) * Phi).sum(-1)
                               for d in range(D)], -1)  # (1 or n, N, D)
            sq = O * ((Y - fit) ** 2 + hvh)
            noise = (sq.sum((0, 1)) / O.sum((0, 1))).clamp_min(self.min_noise)
        return mu, Sigma, noise
