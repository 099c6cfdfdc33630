"""A tiny two-model database with analytic bases, standing in for StackedModels in the objective's tests.

Normalised Gaussian bases (K per joint, block diagonal over D joints), b = 0, so the maths is a ProMP's and every
quantity has a closed form that the tests can recompute independently.
"""

from __future__ import annotations

import math

import torch


class ToyStacked:
    def __init__(self, n_basis: int = 4, n_joints: int = 2, dtype=torch.float64) -> None:
        K, D = n_basis, n_joints
        self.K, self.D = K, D
        self.centers = torch.linspace(0, 1, K, dtype=dtype)
        self.width = 1.0 / K
        m = K * D
        w_squat = torch.tensor([0.0, 60.0, 60.0, 0.0], dtype=dtype)[:K]
        w_stoop = torch.tensor([0.0, 20.0, 20.0, 0.0], dtype=dtype)[:K]
        arm = torch.tensor([0.0, 30.0, 30.0, 0.0], dtype=dtype)[:K]
        self.prior_mean = torch.stack([torch.cat([w_squat, arm]), torch.cat([w_stoop, 2 * arm])])[:, :m]
        self.prior_covariance = torch.stack([25.0 * torch.eye(m, dtype=dtype), 16.0 * torch.eye(m, dtype=dtype)])
        self.noise_covariance = torch.full((2, D), 4.0, dtype=dtype)
        self.duration = torch.tensor([2.0, 1.6], dtype=dtype)
        self.sigma_avg = torch.tensor([4.0, 3.5], dtype=dtype)
        self.log_prior = torch.full((2,), -math.log(2), dtype=dtype)

    def _phi(self, s):
        g = torch.exp(-0.5 * ((s[..., None] - self.centers) / self.width) ** 2)
        dg = -g * (s[..., None] - self.centers) / self.width**2
        total, dtotal = g.sum(-1, keepdim=True), dg.sum(-1, keepdim=True)
        return g / total, (dg * total - g * dtotal) / total**2

    def _block(self, phi):
        eye = torch.eye(self.D, dtype=phi.dtype)
        return (eye[:, :, None] * phi[..., None, None, :]).reshape(*phi.shape[:-1], self.D, self.D * self.K)

    def basis(self, s):
        phi, _ = self._phi(s)
        H = self._block(phi)
        return H, torch.zeros(H.shape[:-1], dtype=H.dtype)

    def basis_derivative(self, s):
        _, dphi = self._phi(s)
        H = self._block(dphi)
        return H, torch.zeros(H.shape[:-1], dtype=H.dtype)

    def _model_axis(self, s):  # s (*B, M, T) -> prior mean broadcast (M, 1, m)
        return self.prior_mean[:, None, :]

    def mean(self, s):
        H, b = self.basis(s)
        return (H @ self._model_axis(s)[..., None])[..., 0] + b

    def mean_derivative(self, s):
        H, b = self.basis_derivative(s)
        return (H @ self._model_axis(s)[..., None])[..., 0] + b


def sample_motions(toy: ToyStacked, label: int, n: int, rate: float = 25.0, generator=None):
    """n trajectories of model ``label`` at random speeds 0.8-1.25: list of (values (T, D), speed)."""
    out = []
    for _ in range(n):
        speed = float(torch.empty(()).uniform_(0.8, 1.25, generator=generator))
        chol = torch.linalg.cholesky(toy.prior_covariance[label])
        x = toy.prior_mean[label] + chol @ torch.randn(chol.shape[0], generator=generator, dtype=chol.dtype)
        T = int(round(float(toy.duration[label]) / speed * rate)) + 1
        s = (torch.arange(T, dtype=x.dtype) / rate * speed / toy.duration[label]).clamp(0, 1)
        H, b = toy.basis(s)
        y = (H @ x) + b + 2.0 * torch.randn(T, toy.D, generator=generator, dtype=x.dtype)
        out.append((y, speed))
    return out


class ToyDatabase:
    """Database-like wrapper of :class:`ToyStacked` (names, log_prior, stacked())."""

    def __init__(self, **kw) -> None:
        self._stacked = ToyStacked(**kw)
        self.names = ["squat", "stoop"]
        self.log_prior = self._stacked.log_prior

    def stacked(self) -> ToyStacked:
        return self._stacked


def toy_pair_datasets(progress_train=None, n: int = 4, rate: float = 25.0, seed: int = 0):
    """(train, val) PairDatasets of toy motions: random progress for train, 20/50/80 % for val."""
    from torchmotion.training.pairs import PairDataset

    toy = ToyStacked()
    g = torch.Generator().manual_seed(seed)
    demos = [(y, label, rate) for label in (0, 1) for y, _ in sample_motions(toy, label, n, rate, g)]
    return PairDataset(demos, progress=progress_train), PairDataset(demos, progress=(0.2, 0.5, 0.8))


def _toy_save(self, path) -> None:
    s = self._stacked
    torch.save({"prior_mean": s.prior_mean, "prior_covariance": s.prior_covariance,
                "noise_covariance": s.noise_covariance, "duration": s.duration, "sigma_avg": s.sigma_avg}, path)


def _toy_load(path) -> ToyDatabase:
    state = torch.load(path, weights_only=True)
    db = ToyDatabase()
    for k, v in state.items():
        setattr(db._stacked, k, v)
    return db


ToyDatabase.save = _toy_save
ToyDatabase.load = staticmethod(_toy_load)


def toy_system_class():
    """TuningSystem reading toy database files (defined lazily: importing Lightning is slow)."""
    global _TOY_SYSTEM
    if _TOY_SYSTEM is None:
        from torchmotion.training.system import TuningSystem

        class ToyTuningSystem(TuningSystem):
            load_database = staticmethod(ToyDatabase.load)

        ToyTuningSystem.__qualname__ = "ToyTuningSystem"
        _TOY_SYSTEM = ToyTuningSystem
        globals()["ToyTuningSystem"] = ToyTuningSystem  # picklable by reference (ddp_spawn)
    return _TOY_SYSTEM


_TOY_SYSTEM = None


def __getattr__(name: str):
    if name == "ToyTuningSystem":  # unpickling in a spawned process (ddp_spawn) looks it up here
        return toy_system_class()
    raise AttributeError(name)
