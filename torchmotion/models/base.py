"""The one abstraction of torchmotion: a linear-Gaussian trajectory model (DESIGN.md section 1).

Generative model at phases ``s_1..s_T`` (pseudo-code)::

    x ~ N(prior_mean, prior_covariance)                      # (m,)
    for t in 1..T:
        y[t] = H(s_t) @ x + b(s_t) + eps_t,  eps_t ~ N(0, diag(noise_scale * noise_covariance))   # (D,)

Subclasses (PPCA, ProMP) only say how ``H(s)``, ``b(s)`` and their phase derivatives are evaluated and how the
model is fitted; the marginal (eq. 4), its log-density, conditioning (eqs. 8-10) and prediction live here once.

Phases must lie in ``[0, 1]``: values within ``1e-6`` of the range are clamped (round-off of ``v t / T_nom``),
anything further out is rejected with a ``ValueError`` (a model says nothing about its motion's continuation).
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn

from torchmotion.functional.conditioning import condition as _condition
from torchmotion.functional.gaussian import (
    linear_gaussian_log_prob,
    linear_gaussian_mean_var,
    marginal as _marginal,
)

__all__ = ["TrajectoryModel", "check_phase"]

PHASE_TOLERANCE = 1e-6


def check_phase(s: torch.Tensor, name: str = "phase") -> torch.Tensor:
    """Validate phases: finite and in ``[0, 1]`` (round-off within ``1e-6`` is clamped), else ``ValueError``."""
    if not torch.is_tensor(s) or not s.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {type(s).__name__} {getattr(s, 'dtype', '')}")
    if s.numel() == 0:
        return s
    lo, hi = torch.aminmax(s.detach())  # one fused reduction: the cheapest check on the hot path
    lo, hi = lo.item(), hi.item()
    if not (lo >= -PHASE_TOLERANCE and hi <= 1.0 + PHASE_TOLERANCE):  # NaN fails both
        raise ValueError(f"{name} must lie in [0, 1] (got values in [{lo:.6g}, {hi:.6g}])")
    if lo < 0.0 or hi > 1.0:
        s = s.clamp(0.0, 1.0)  # only round-off is left to clamp
    return s


class TrajectoryModel(nn.Module):
    """Base class: ``f(s) = H(s) x + b(s) + eps``, ``x ~ N(mu_x, Sigma_x)``, ``eps ~ N(0, Sigma_y)``.

    Attributes:
        joint_names: the ``D`` joints, in column order.
        rate: sampling rate of the training data (Hz).
        duration: buffer, ``T_nom`` in seconds (mean raw duration of the training demonstrations).
        prior_mean, prior_covariance: buffers ``(m,)``, ``(m, m)`` (batched ``(*B, m)`` after a batched condition).
        noise_covariance: buffer ``(D,)``, diagonal observation-noise variances as fitted.
        noise_scale: buffer ``()``, multiplier of ``noise_covariance`` (see :meth:`calibrate_noise`).
    """

    def __init__(self) -> None:
        super().__init__()
        self.joint_names: tuple[str, ...] = ()
        self.rate: float = float("nan")
        self._fit_options: dict[str, Any] = {}
        self.register_buffer("duration", torch.tensor(float("nan")))
        self.register_buffer("prior_mean", torch.zeros(0))
        self.register_buffer("prior_covariance", torch.zeros(0, 0))
        self.register_buffer("noise_covariance", torch.zeros(0))
        self.register_buffer("noise_scale", torch.tensor(1.0))

    # ----- what subclasses provide ---------------------------------------------------------------------------
    def _basis(self, s: torch.Tensor, derivative: bool) -> tuple[torch.Tensor, ...]:
        """``(H, b)`` or ``(H, b, dH, db)`` at validated phases ``s`` (*S) -> (*S, D, m), (*S, D)."""
        raise NotImplementedError

    def config(self) -> dict[str, Any]:
        """Constructor arguments (plain numbers / strings), enough to rebuild the model before loading state."""
        raise NotImplementedError

    def fit(self, demos, durations, joint_names, rate, method: str = "closed_form", mask=None):  # pragma: no cover
        raise NotImplementedError

    # ----- shape helpers -------------------------------------------------------------------------------------
    @property
    def n_latent(self) -> int:
        return int(self.prior_mean.shape[-1])

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def is_fitted(self) -> bool:
        return self.prior_mean.numel() > 0

    @property
    def observation_noise(self) -> torch.Tensor:
        """``noise_scale * noise_covariance``: the diagonal ``Sigma_y`` used everywhere, ``(D,)``."""
        return self.noise_covariance * self.noise_scale

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise RuntimeError(f"{type(self).__name__} is not fitted; call fit(...) or load a database first")

    def _check_obs(self, y: torch.Tensor, name: str = "observations") -> None:
        if y.dim() < 2 or y.shape[-1] != self.n_joints:
            raise ValueError(
                f"{name} have shape {tuple(y.shape)} but the model expects (*B, T, {self.n_joints}) with joints "
                f"{list(self.joint_names)}"
            )
        if torch.isnan(y).any():
            raise ValueError(f"{name} contain NaN (mask or drop missing samples first)")

    # ----- evaluation ----------------------------------------------------------------------------------------
    def basis(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``H(s)`` and ``b(s)``.

        Shape:
            ``s`` ``(*S)``; returns ``(*S, D, m)``, ``(*S, D)``.
        """
        self._require_fitted()
        return self._basis(check_phase(s), False)

    def basis_derivative(self, s: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``dH/ds`` and ``db/ds``.

        Shape:
            ``s`` ``(*S)``; returns ``(*S, D, m)``, ``(*S, D)``.
        """
        self._require_fitted()
        _, _, dH, db = self._basis(check_phase(s), True)
        return dH, db

    def mean(self, s: torch.Tensor, prior_mean: torch.Tensor | None = None) -> torch.Tensor:
        """Mean trajectory ``H(s) mu + b(s)``.

        Shape:
            ``s`` ``(*S)``, ``prior_mean`` ``(m,)``; returns ``(*S, D)``.
        """
        H, b = self.basis(s)
        mu = self.prior_mean if prior_mean is None else prior_mean
        return (H @ mu.unsqueeze(-1)).squeeze(-1) + b

    def mean_derivative(self, s: torch.Tensor, prior_mean: torch.Tensor | None = None) -> torch.Tensor:
        """``d/ds`` of the mean trajectory.

        Shape:
            ``s`` ``(*S)``; returns ``(*S, D)``.
        """
        dH, db = self.basis_derivative(s)
        mu = self.prior_mean if prior_mean is None else prior_mean
        return (dH @ mu.unsqueeze(-1)).squeeze(-1) + db

    def _at(self, s: torch.Tensor):
        if s.dim() < 1:
            raise ValueError(f"phases must be (*B, T), got a scalar; use s.reshape(1)")
        H, b = self.basis(s)
        return H, b, self.prior_mean, self.prior_covariance, self.observation_noise

    def marginal(self, s: torch.Tensor):
        """Eq. 4 at phases ``s`` as a ``torch.distributions`` object over the flattened (time-major) trajectory.

        Shape:
            ``s`` ``(*B, T)``; ``batch_shape`` ``*B``, ``event_shape`` ``(T*D,)`` (``y.reshape(*B, T*D)``).
        """
        return _marginal(*self._at(s))

    predict = marginal

    def predict_mean_var(self, s: torch.Tensor, observation_noise: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and per-sample variance at ``s``, never building the full covariance.

        Args:
            s: phases. observation_noise: include ``Sigma_y`` (predictive of a measurement) or not (of ``f``).

        Shape:
            ``s`` ``(*B, T)``; returns ``(*B, T, D)`` twice.
        """
        H, b, mu, Sigma, noise = self._at(s)
        return linear_gaussian_mean_var(H, b, mu, Sigma, noise if observation_noise else None)

    def log_prob(self, y: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Log-density of observation sets under eq. 4 (the intent likelihood of III-D).

        Shape:
            ``y`` ``(*B, T, D)``, ``s`` ``(*B, T)`` (broadcasts); returns ``(*B,)``.
        """
        self._check_obs(y)
        return linear_gaussian_log_prob(y, *self._at(s))

    forward = log_prob

    def condition(
        self, s_obs: torch.Tensor, y_obs: torch.Tensor, process_noise: float | torch.Tensor = 0.0
    ) -> tuple["TrajectoryModel", torch.Tensor]:
        """Kalman update of ``(mu_x, Sigma_x)`` on observations (eqs. 8-10).

        Args:
            s_obs: phases of the observations. y_obs: observations.
            process_noise: ``rho_cond^2``, added to ``Sigma_x`` first (constant process model).

        Returns:
            ``(conditioned model, nis)``: a shallow copy sharing the basis, with the new prior; NIS of the update
            (chi-square with ``T*D`` degrees of freedom when consistent).

        Shape:
            ``s_obs`` ``(*B, T)``, ``y_obs`` ``(*B, T, D)``; NIS ``(*B,)``; a batched update gives a model whose
            ``prior_mean`` is ``(*B, m)``.
        """
        self._check_obs(y_obs, "conditioning observations")
        H, b, mu, Sigma, noise = self._at(s_obs)
        mu_c, Sigma_c, nis = _condition(mu, Sigma, H, b, noise, y_obs, process_noise)
        return self.with_prior(mu_c, Sigma_c), nis

    def with_prior(self, prior_mean: torch.Tensor, prior_covariance: torch.Tensor) -> "TrajectoryModel":
        """A shallow copy sharing basis and noise, with another latent distribution."""
        new = copy.copy(self)
        new._buffers = dict(self._buffers)
        new._parameters = dict(self._parameters)
        new._modules = dict(self._modules)
        new._buffers["prior_mean"] = prior_mean
        new._buffers["prior_covariance"] = prior_covariance
        return new

    def sigma_avg(self, n_phases: int = 101) -> torch.Tensor:
        """Mean over phase (``n_phases`` evenly in [0, 1]) and joints of the marginal standard deviation (III-C)."""
        s = torch.linspace(0, 1, n_phases, dtype=self.prior_mean.dtype, device=self.prior_mean.device)
        _, var = self.predict_mean_var(s)
        return var.sqrt().mean((-2, -1))

    # ----- persistence helpers (MotionDatabase) --------------------------------------------------------------
    def state_tensors(self) -> dict[str, torch.Tensor]:
        """All buffers as plain detached tensors (what a database file stores)."""
        return {k: v.detach().clone() for k, v in self._buffers.items() if v is not None}

    def load_state_tensors(self, state: dict[str, torch.Tensor], joint_names, rate: float) -> "TrajectoryModel":
        """Install buffers saved by :meth:`state_tensors` (shapes may differ from the empty constructor ones)."""
        missing = set(self._buffers) - set(state)
        unknown = set(state) - set(self._buffers)
        if missing or unknown:
            raise ValueError(
                f"{type(self).__name__}: stored tensors do not match the model (missing {sorted(missing)}, "
                f"unexpected {sorted(unknown)})"
            )
        for k, v in state.items():
            if not torch.is_tensor(v):
                raise ValueError(f"{type(self).__name__}: stored field {k!r} is not a tensor")
            self._buffers[k] = v
        self.joint_names = tuple(str(j) for j in joint_names)
        self.rate = float(rate)
        if self.noise_covariance.shape != (self.n_joints,):
            raise ValueError(
                f"{type(self).__name__}: noise_covariance {tuple(self.noise_covariance.shape)} does not fit "
                f"{self.n_joints} joints {list(self.joint_names)}"
            )
        return self

    def _state_shapes(self) -> dict[str, tuple[int, ...]]:
        """The shape each stored tensor must have, given the latent size and joints (checked at load)."""
        m, D = self.n_latent, self.n_joints
        return {"prior_mean": (m,), "prior_covariance": (m, m), "noise_covariance": (D,), "noise_scale": (),
                "duration": ()}

    def calibrate_noise(self, demos: torch.Tensor, durations: torch.Tensor | None = None, **kwargs) -> torch.Tensor:
        """Choose ``noise_scale`` by leave-one-demonstration-out predictive density (see
        :func:`torchmotion.models.calibration.calibrate_noise_scale`); sets the buffer and returns the scale."""
        from torchmotion.models.calibration import calibrate_noise_scale

        scale = calibrate_noise_scale(self, demos, durations, **kwargs)
        self.noise_scale = scale.to(self.noise_scale)
        return self.noise_scale

    def extra_repr(self) -> str:
        if not self.is_fitted:
            return "not fitted"
        return (f"joints={list(self.joint_names)}, m={self.n_latent}, T_nom={float(self.duration):.3g}s, "
                f"rate={self.rate}")
