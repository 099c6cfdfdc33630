"""Every model of a database at once: the ``(*B, M, ...)`` view the online predictor evaluates at 100 Hz.

Models are padded to a common latent size ``m``: the padding gets zero columns in ``H`` and an ``N(0, 1)``
prior independent of the rest, so it never couples to an observation and every density, conditional and
prediction is exactly that of the unpadded model. Homogeneous databases take one fused path: PPCA models on
the same grid stack their spline tables (one gather for all models), ProMPs with the same bases share one
basis evaluation (``H`` does not depend on the weights), and their conditioning and ``log_prob`` never build the
block-diagonal ``H = I_D (x) phi^T`` (:func:`~torchmotion.functional.conditioning_kron.condition_kron`,
:func:`~torchmotion.functional.gaussian.kron_log_prob`, with the prior's tables cached here). Mixed databases fall
back to a loop over models.
"""

from __future__ import annotations

from typing import Sequence

import torch

from torchmotion.functional.conditioning import condition as _condition
from torchmotion.functional.conditioning_kron import condition_kron, kron_tables
from torchmotion.functional.gaussian import (
    kron_log_prob,
    linear_gaussian_log_prob,
    linear_gaussian_mean_var,
    psd_safe_cholesky,
)
from torchmotion.functional.interpolation import cubic_spline_evaluate, linear_interpolate
from torchmotion.models._ppoly import SplineTable
from torchmotion.models.base import TrajectoryModel, check_phase
from torchmotion.models.ppca import PPCA
from torchmotion.models.promp import ProMP, basis_from_differences, shift_free

__all__ = ["StackedModels"]


class StackedModels:
    """``M`` trajectory models evaluated together; phases carry a model axis: ``s`` ``(*B, M, T)``.

    Attributes:
        names: model names. joint_names: the ``D`` joints. n_latent: common (padded) ``m``.
        prior_mean ``(M, m)``, prior_covariance ``(M, m, m)``, prior_scale_tril ``(M, m, m)`` (cached factor),
        noise_covariance ``(M, D)`` (the effective ``Sigma_y``, each model's ``noise_scale`` included),
        duration ``(M,)`` (``T_nom``, s), sigma_avg ``(M,)``.
    """

    def __init__(self, models: Sequence[TrajectoryModel], names: Sequence[str] | None = None) -> None:
        models = list(models)
        if not models:
            raise ValueError("StackedModels: no models")
        for model in models:
            model._require_fitted()
        self.models = models
        self.names = list(names) if names is not None else [f"model{i}" for i in range(len(models))]
        self.joint_names = tuple(models[0].joint_names)
        for name, model in zip(self.names, models):
            if tuple(model.joint_names) != self.joint_names:
                raise ValueError(f"StackedModels: {name!r} has joints {list(model.joint_names)}, "
                                 f"expected {list(self.joint_names)}")
        M, D = len(models), len(self.joint_names)
        self.n_latent = m = max(model.n_latent for model in models)
        dtype = models[0].prior_mean.dtype
        self.prior_mean = torch.zeros(M, m, dtype=dtype)
        self.prior_covariance = torch.eye(m, dtype=dtype).repeat(M, 1, 1)
        for i, model in enumerate(models):
            k = model.n_latent
            self.prior_mean[i, :k] = model.prior_mean.to(dtype)
            self.prior_covariance[i, :k, :k] = model.prior_covariance.to(dtype)
        self.prior_scale_tril = psd_safe_cholesky(self.prior_covariance)
        self.noise_covariance = torch.stack([model.observation_noise.detach().to(dtype) for model in models])
        self.duration = torch.stack([model.duration.detach().to(dtype) for model in models])
        self.sigma_avg = torch.stack([model.sigma_avg().detach().to(dtype) for model in models])
        self._mode = self._choose_mode()

    def _choose_mode(self) -> str:
        first = self.models[0]
        if all(type(model) is PPCA for model in self.models):
            same = all(
                model.interpolation == first.interpolation and torch.equal(model.knots, first.knots)
                for model in self.models
            )
            if same:
                M, D, m = len(self.models), len(self.joint_names), self.n_latent
                N = first.knots.shape[0]

                def padded(table):  # (N, D + D*k) -> (N, D + D*m)
                    k = (table.shape[-1] - D) // D
                    H = torch.zeros(N, D, m, dtype=table.dtype)
                    H[..., :k] = table[:, D:].reshape(N, D, k)
                    return torch.cat([table[:, :D], H.reshape(N, D * m)], -1)

                self._table = torch.stack([padded(model.table) for model in self.models])  # (M, N, C)
                self._second = torch.stack([padded(model.second) for model in self.models])
                self._knots = first.knots
                self._spline = None  # power-form tables (fewer ops per evaluation) unless they take gradients
                if not (self._table.requires_grad or self._second.requires_grad):
                    second = self._second if first.interpolation == "cubic" else None
                    self._spline = SplineTable(self._knots, self._table, second)
                return "ppca"
        if all(type(model) is ProMP for model in self.models):
            if all(model.n_basis == first.n_basis and model.width == first.width for model in self.models):
                centers = first.centers
                # Centres at exactly 0 and 1 let the phase check reuse s - centres (see _promp_phi).
                ends = bool(centers[0] == 0.0) and bool(centers[-1] == 1.0)
                self._promp = (centers, first.width, not shift_free(first.n_basis, first.width), ends)
                # constants of the prior's Kronecker-basis conditioning (functional.conditioning_kron.KronTables)
                self._kron = kron_tables(self.prior_mean, self.prior_covariance, self.noise_covariance,
                                         self.prior_scale_tril)
                self._kron_noise = self._kron._replace(joint=None, information=None, scale_tril_t=None)  # any prior
                self._log_det_noise = self.noise_covariance.log().sum(-1)
                return "promp"
        return "loop"

    @property
    def n_models(self) -> int:
        return len(self.models)

    def _check_phase(self, s: torch.Tensor) -> torch.Tensor:
        if s.dim() < 2 or s.shape[-2] != self.n_models:
            raise ValueError(f"stacked phases must be (*B, M={self.n_models}, T), got {tuple(s.shape)}")
        return check_phase(s)

    def _promp_phi(self, s: torch.Tensor) -> torch.Tensor:
        """The ProMP basis values ``phi`` ``(*B, M, T, K)`` at phases ``(*B, M, T)``, checked like
        :func:`check_phase` by one reduction of ``s - c`` (needed anyway): with centres from exactly 0 to 1,
        ``max(s - c) = max(s)`` and ``min(s - c) = min(s) - 1``, so both within ``[-1, 1]`` means every phase
        is in [0, 1] (to the rounding of ``min(s) - 1``, below which ``phi`` cannot tell ``s`` from 0); anything
        else (out of range, NaN, round-off to clamp) goes to :func:`check_phase`, which decides."""
        if s.dim() < 2 or s.shape[-2] != self.n_models:
            raise ValueError(f"stacked phases must be (*B, M={self.n_models}, T), got {tuple(s.shape)}")
        centers, width, shift, ends = self._promp
        if not (ends and s.is_floating_point() and s.numel()):
            s = check_phase(s)  # raises on non-float phases; the general check otherwise
            ends = False
        if s.dtype != centers.dtype:
            s = s.to(centers.dtype)
        diff = s.unsqueeze(-1) - centers
        if ends:
            lo, hi = torch.aminmax(diff)  # diff is contiguous: no copy, unlike s (often an expanded view)
            if not (lo.item() >= -1.0 and hi.item() <= 1.0):
                diff = check_phase(s).unsqueeze(-1) - centers
        if s.shape[-1] == 1:  # one phase per model: torch.softmax is one op for the four of the hand-written
            # form (faster here; slower from ~10 rows on), the same normalised exponentials to round-off
            return torch.softmax(diff * diff * (-0.5 / width), -1)
        return basis_from_differences(diff, width, False, shift)[0]

    def _basis(self, s: torch.Tensor, derivative: bool):
        s = self._check_phase(s)
        D, m = len(self.joint_names), self.n_latent
        if self._mode == "ppca":
            s = s.to(self._table.dtype)
            if self._spline is not None:
                val, dval = self._spline.evaluate(s, derivative)
            elif self.models[0].interpolation == "cubic":
                val, dval = cubic_spline_evaluate(self._knots, self._table, self._second, s, derivative)
            else:
                val, dval = linear_interpolate(self._knots, self._table, s, derivative)
            out = (val[..., D:].reshape(*s.shape, D, m), val[..., :D])
            if derivative:
                out = (dval[..., D:].reshape(*s.shape, D, m), dval[..., :D])
            return out
        if self._mode == "promp":
            out = self.models[0]._basis(s, derivative)
            return out[2:] if derivative else out
        parts = []
        for i, model in enumerate(self.models):
            out = model._basis(s[..., i, :], derivative)
            H, b = out[2:] if derivative else out
            H = torch.nn.functional.pad(H, (0, m - H.shape[-1]))
            parts.append((H, b))
        return torch.stack([p[0] for p in parts], -4), torch.stack([p[1] for p in parts], -3)

    def basis(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Shape: ``s`` ``(*B, M, T)``; returns ``H`` ``(*B, M, T, D, m)``, ``b`` ``(*B, M, T, D)``."""
        return self._basis(s, False)

    def basis_derivative(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Shape: ``s`` ``(*B, M, T)``; returns ``dH/ds`` ``(*B, M, T, D, m)``, ``db/ds`` ``(*B, M, T, D)``."""
        return self._basis(s, True)

    def mean(self, s: torch.Tensor, prior_mean: torch.Tensor | None = None) -> torch.Tensor:
        """Shape: ``s`` ``(*B, M, T)``, ``prior_mean`` ``(*B, M, m)``; returns ``(*B, M, T, D)``."""
        H, b = self.basis(s)
        mu = self.prior_mean if prior_mean is None else prior_mean
        return (H @ mu[..., None, :, None]).squeeze(-1) + b

    def mean_derivative(self, s: torch.Tensor, prior_mean: torch.Tensor | None = None) -> torch.Tensor:
        """Shape: ``s`` ``(*B, M, T)``; returns ``(*B, M, T, D)``."""
        dH, db = self.basis_derivative(s)
        mu = self.prior_mean if prior_mean is None else prior_mean
        return (dH @ mu[..., None, :, None]).squeeze(-1) + db

    def _check_obs(self, y: torch.Tensor) -> None:
        if y.dim() < 2 or y.shape[-1] != len(self.joint_names):
            raise ValueError(f"observations {tuple(y.shape)} must be (*B, T, {len(self.joint_names)}) with joints "
                             f"{list(self.joint_names)}")

    def log_prob(self, y: torch.Tensor, s: torch.Tensor, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Log-density of each observation set under every (prior) model, eq. 4.

        Args:
            y: observations. s: their phases under each model. noise: overrides ``noise_covariance``.

        Shape:
            ``y`` ``(*B, T, D)``, ``s`` ``(*B, M, T)``, ``noise`` ``(M, D)``; returns ``(*B, M)``.
        """
        self._check_obs(y)
        if self._mode == "promp" and noise is None and y.shape[-2] * y.shape[-1] > self.n_latent:
            t = self._kron  # the Woodbury form without H, from the cached tables of the prior and the noise
            return kron_log_prob(y.unsqueeze(-3), self._promp_phi(s), t.information, t.pick_information,
                                 self._log_det_noise)
        H, b = self.basis(s)
        noise = self.noise_covariance if noise is None else noise
        return linear_gaussian_log_prob(
            y.unsqueeze(-3), H, b, self.prior_mean, None, noise, scale_tril=self.prior_scale_tril
        )

    def condition(
        self,
        s_obs: torch.Tensor,
        y_obs: torch.Tensor,
        process_noise: float | torch.Tensor = 0.0,
        prior_mean: torch.Tensor | None = None,
        prior_covariance: torch.Tensor | None = None,
        noise: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Condition every model on the observations (eqs. 8-10); ProMPs by
        :func:`~torchmotion.functional.conditioning_kron.condition_kron`.

        Shape:
            ``s_obs`` ``(*B, M, T)``, ``y_obs`` ``(*B, T, D)``, priors ``(*B, M, m)``/``(*B, M, m, m)``;
            returns ``mu`` ``(*B, M, m)``, ``Sigma`` ``(*B, M, m, m)``, ``nis`` ``(*B, M)``.
        """
        self._check_obs(y_obs)
        own_noise = noise is None
        own_prior = own_noise and prior_mean is None and prior_covariance is None
        mu = self.prior_mean if prior_mean is None else prior_mean
        Sigma = self.prior_covariance if prior_covariance is None else prior_covariance
        noise = self.noise_covariance if noise is None else noise
        tril = self.prior_scale_tril if prior_covariance is None else None  # cached factor of the prior
        if self._mode == "promp":  # H = I_D (x) phi^T: contractions with phi, no block-diagonal H
            # cached constants of the database's own prior and noise, or of its noise alone
            tables = self._kron if own_prior else self._kron_noise if own_noise else None
            return condition_kron(mu, Sigma, self._promp_phi(s_obs), noise, y_obs.unsqueeze(-3), process_noise,
                                  scale_tril=tril, tables=tables)
        H, b = self.basis(s_obs)
        return _condition(mu, Sigma, H, b, noise, y_obs.unsqueeze(-3), process_noise, scale_tril=tril)

    def predict_mean_var(
        self,
        s: torch.Tensor,
        prior_mean: torch.Tensor | None = None,
        prior_covariance: torch.Tensor | None = None,
        observation_noise: bool = True,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and per-sample variance of every model. Shape: ``s`` ``(*B, M, T)``; returns ``(*B, M, T, D)``."""
        H, b = self.basis(s)
        mu = self.prior_mean if prior_mean is None else prior_mean
        Sigma = self.prior_covariance if prior_covariance is None else prior_covariance
        return linear_gaussian_mean_var(H, b, mu, Sigma, self.noise_covariance if observation_noise else None)
