"""The tuning *system*: a LightningModule around a :class:`~torchmotion.online.MotionPredictor` whose noise
parameters it learns.

The database (learned in closed form or by EM, never by this optimiser) is held fixed; only the predictor's own
noise parameters (``predictor.params``, :class:`~torchmotion.online.params.OnlineParameters`) named in ``tune``
are trained, on held-out subjects' (observed prefix, future) pairs, by the loss

    NLPD(true future | predictor.predict) + cross_entropy_weight * bounded CE(intent posterior)

of a scan of the shipped ``predictor.step`` (:func:`~torchmotion.training.objective.run_episode`). The tuned values
ARE the predictor's parameters: :meth:`TuningSystem.online_config` is the OnlineConfig that rebuilds it.

The database travels inside every Lightning checkpoint (``checkpoint["torchmotion"]``, its portable file as
bytes, with the tuned OnlineConfig), so a checkpoint reloads and exports without the data that built it.
"""

from __future__ import annotations

import contextvars
import warnings
from collections.abc import Sequence

import lightning.pytorch as L
import torch

from torchmotion.online import MotionPredictor, OnlineConfig
from torchmotion.online.params import PARAMETER_NAMES, parameters_read
from torchmotion.training.checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_KEY,
    CheckpointError,
    _database_class,
    database_from_tensor,
    database_to_tensor,
    read_checkpoint,
)
from torchmotion.training.objective import Episode, EpisodeResult, episode_loss, run_episode
from torchmotion.training.safe_io import require_weights_only
from torchmotion.training.scoring import LevelScores

__all__ = ["TuningSystem", "CheckpointError", "CHECKPOINT_KEY", "database_to_tensor", "database_from_tensor",
           "DEFAULT_TUNE"]

#: what the default pipeline (phase belief, labelled onset) reads of the noise parameters: Q, R and gamma only
#: enter the IEKF and the soft-DTW onset (conditioning_noise, initial_variance, observation_noise_scale,
#: belief_obs_weight)
DEFAULT_TUNE = parameters_read(OnlineConfig(), onset_detected=False)
#: the file TuningSystem.load_from_checkpoint is reading (named in errors of its on_load_checkpoint)
_LOADING: contextvars.ContextVar[str | None] = contextvars.ContextVar("torchmotion_loading_checkpoint", default=None)


class TuningSystem(L.LightningModule):
    """Learns the noise parameters of the online pipeline end to end, through its own step.

    Args:
        database: path of a database file (written by torchmotion fit); None takes the data module's fold
            database at setup (the fold protocol), or the one restored from a checkpoint.
        online: OnlineConfig fields: the pipeline's settings and the parameters' initial values (missing: the
            defaults; process_noise per sample, as in every config).
        tune: names of the parameters to learn (torchmotion.online.params.PARAMETER_NAMES); the others stay at
            their initial values, and so do those the pipeline does not read (parameters_read: a warning says
            which), so that every learned parameter gets a gradient (DDP needs that).
        cross_entropy_weight: weight of the bounded intent cross-entropy in the loss.
        lr: Adam learning rate on the raw parameters (a relative step per update).
        start: onset (each pair's prefix starts inside a motion at its labelled onset) or stream (from the
            lead-in before it: the predictor's onset rule starts the motion; with online.onset soft_dtw, gamma is
            learned too; needs a data module with lead_in > 0).
        max_future: future samples (spread evenly) in the joint predictive density of each pair.
        eps: floor of the true model's probability in the bounded cross-entropy (at most -log(eps) per pair).
        levels: progress levels reported separately.
        figures: log a figure of predictions with bands at every validation epoch (TensorBoard only).
            TensorBoard's hp_metric is the mean log predictive density of the validation pairs, then of the
            held-out subject's after test.

    Shape:
        batches are :class:`~torchmotion.training.objective.Episode` s; see there.
    """

    #: reads a database file (a static method so that a system over another database kind can override it)
    load_database = staticmethod(lambda path: _database_class().load(path))

    def __init__(
        self,
        database: str | None = None,
        online: dict | None = None,
        tune: Sequence[str] = DEFAULT_TUNE,
        cross_entropy_weight: float = 1.0,
        lr: float = 0.05,
        start: str = "onset",
        max_future: int = 50,
        eps: float = 0.05,
        levels: Sequence[float] = (0.2, 0.5, 0.8),
        figures: bool = True,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        try:
            self.config = OnlineConfig(**(online or {}))
        except (TypeError, ValueError) as error:
            raise ValueError(f"TuningSystem: bad 'online' settings {online}: {error}") from None
        unknown = sorted(set(tune) - set(PARAMETER_NAMES))
        if unknown:
            raise ValueError(f"TuningSystem: unknown noise parameter(s) {unknown} in 'tune'; known: "
                             f"{list(PARAMETER_NAMES)}")
        if start not in ("onset", "stream"):
            raise ValueError(f"TuningSystem: start must be 'onset' or 'stream', got {start!r}")
        read = parameters_read(self.config, onset_detected=start == "stream")
        unused = [name for name in tune if name not in read]
        if unused:
            warnings.warn(f"TuningSystem: {unused} are not read by this pipeline (phase {self.config.phase!r}, onset "
                          f"{self.config.onset!r}, start {start!r}): they keep their values and are not tuned "
                          f"(they would get no gradient)", stacklevel=2)
        #: the parameters that are learned: those of ``tune`` that the pipeline reads
        self.tuned = tuple(name for name in PARAMETER_NAMES if name in tune and name in read)
        self.predictor: MotionPredictor | None = None
        self._database = None
        self._scores: dict[str, LevelScores] = {}
        self._figure_batch: Episode | None = None
        if database is not None:
            self.set_database(self.load_database(database))

    # -- the database ---------------------------------------------------------------------------------
    def set_database(self, database) -> None:
        """Use ``database`` (a MotionDatabase): the predictor over it (float64) starts at the config's values."""
        self._database = database.double() if hasattr(database, "double") else database
        self.predictor = MotionPredictor(self._database, self.config, dtype=torch.float64)
        for name in PARAMETER_NAMES:
            getattr(self.predictor.params, f"raw_{name}").requires_grad_(name in self.tuned)

    @property
    def params(self):
        """The predictor's noise parameters (the tuned values)."""
        self._require_database()
        return self.predictor.params

    def online_config(self) -> OnlineConfig:
        """The OnlineConfig of the current values: ``MotionPredictor(database, system.online_config())`` is the
        predictor being tuned."""
        self._require_database()
        return self.config.replace(**self.predictor.params.config_values())

    @property
    def database(self):
        return self._database

    def setup(self, stage: str) -> None:
        # Lightning restores a ckpt_path after this hook: from here on every load is weights_only=True
        require_weights_only(self._trainer)
        if self._database is None:
            provided = getattr(getattr(self.trainer, "datamodule", None), "database", None)
            if provided is not None:
                self.set_database(provided)
            # else: a checkpoint being resumed provides it (on_load_checkpoint runs after setup)

    def _require_database(self) -> None:
        if self._database is None:
            raise ValueError("TuningSystem has no database: pass database=PATH, or a data module with a "
                             "'database' attribute (FoldDataModule), or resume from a tuning checkpoint")

    def on_fit_start(self) -> None:
        self._require_database()

    def on_test_start(self) -> None:
        self._require_database()

    def on_validation_start(self) -> None:
        self._require_database()

    def on_save_checkpoint(self, checkpoint: dict) -> None:
        if self._database is None:
            raise CheckpointError("cannot checkpoint a TuningSystem without a database")
        checkpoint[CHECKPOINT_KEY] = {
            "format": CHECKPOINT_FORMAT,
            "database": database_to_tensor(self._database),
            "names": list(self._database.names),
            "online": self.online_config().to_dict(),
        }

    def _checkpoint_name(self) -> str:
        """The file being restored: the trainer's ``ckpt_path``, or the one :meth:`load_from_checkpoint` reads."""
        path = getattr(self._trainer, "ckpt_path", None) if self._trainer is not None else None
        return str(path or _LOADING.get() or "the checkpoint")

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        name = self._checkpoint_name()
        payload = checkpoint.get(CHECKPOINT_KEY)
        if not isinstance(payload, dict) or "database" not in payload:
            raise CheckpointError(f"{name}: not a torchmotion tuning checkpoint: no '{CHECKPOINT_KEY}' entry with a "
                                  f"database (keys present: {sorted(checkpoint)})")
        if payload.get("format") != CHECKPOINT_FORMAT:
            raise CheckpointError(f"{name}: tuning checkpoint format {payload.get('format')!r}; this torchmotion "
                                  f"reads format {CHECKPOINT_FORMAT}")
        database = database_from_tensor(payload["database"], self.load_database, self._checkpoint_name())
        if self._database is not None and list(self._database.names) != list(database.names):
            raise CheckpointError(f"checkpoint was tuned for models {list(database.names)}, but this system holds "
                                  f"{list(self._database.names)}")
        self.set_database(database)

    # -- the objective --------------------------------------------------------------------------------
    def forward(self, batch: Episode) -> EpisodeResult:
        self._require_database()
        h = self.hparams
        return run_episode(self.predictor, batch, start=h.start, max_future=h.max_future, eps=h.eps)

    def _loss(self, result: EpisodeResult) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return episode_loss(result, self.hparams.cross_entropy_weight)

    def training_step(self, batch: Episode, batch_idx: int) -> torch.Tensor:
        result = self(batch)
        loss, nlpd, ce = self._loss(result)
        size = batch.y.shape[0]
        self.log_dict({"train/loss": loss, "train/nlpd": nlpd, "train/cross_entropy": ce,
                       "train/intent_accuracy": result.correct.double().mean()}, batch_size=size)
        self.log_dict({f"param/{k}": v for k, v in self.predictor.params.values().items()}, batch_size=size)
        return loss

    def _eval_step(self, stage: str, batch: Episode, batch_idx: int) -> None:
        result = self(batch)
        loss, _, _ = self._loss(result)
        self.log(f"{stage}/loss", loss, batch_size=batch.y.shape[0], sync_dist=True)
        self._scores.setdefault(stage, LevelScores(self.hparams.levels)).update(result, batch.progress, batch.y_future)
        if batch_idx == 0 and stage == "val":
            self._figure_batch = batch

    def validation_step(self, batch: Episode, batch_idx: int) -> None:
        self._eval_step("val", batch, batch_idx)

    def test_step(self, batch: Episode, batch_idx: int) -> None:
        self._eval_step("test", batch, batch_idx)

    def _eval_epoch_end(self, stage: str) -> None:
        scores = self._scores.pop(stage, None)
        if scores is None:
            return
        computed = scores.compute()
        metrics = {f"{stage}/{k}": v for k, v in computed.items() if not k.startswith("count")}
        # TensorBoard's hparams view shows hp_metric (Lightning's placeholder is -1): the mean log predictive
        # density of the true futures, on the tuning subjects' fixed levels (val), then on the held-out subject (test)
        metrics["hp_metric"] = metrics[f"{stage}/lpd"]
        self.log_dict(metrics, sync_dist=True)
        if self.hparams.figures and self.global_rank == 0:
            self._log_reliability(stage, computed)

    def on_validation_epoch_end(self) -> None:
        self._eval_epoch_end("val")
        if self.hparams.figures and self._figure_batch is not None and self.global_rank == 0:
            self._log_figure(self._figure_batch)
        self._figure_batch = None

    def on_test_epoch_end(self) -> None:
        self._eval_epoch_end("test")

    def configure_optimizers(self):
        self._require_database()
        params = [p for p in self.predictor.params.parameters() if p.requires_grad]
        if not params:
            raise ValueError("TuningSystem: 'tune' names no parameter to learn")
        return torch.optim.Adam(params, lr=self.hparams.lr)

    # -- figures ----------------------------------------------------------------------------------------
    def _log_reliability(self, stage: str, computed: dict[str, float]) -> None:
        experiment = getattr(self.logger, "experiment", None) if self.logger is not None else None
        if not hasattr(experiment, "add_figure"):
            return
        from torchmotion.training.figures import reliability_figure

        figure = reliability_figure(computed, self.hparams.levels)
        if figure is not None:
            experiment.add_figure(f"{stage}/reliability", figure, self.global_step)

    def _log_figure(self, batch: Episode) -> None:
        experiment = getattr(self.logger, "experiment", None)
        if not hasattr(experiment, "add_figure"):
            return
        from torchmotion.training.figures import prediction_figure

        with torch.no_grad():
            result = self(batch)
        names = list(self._database.names)
        joints = list(getattr(self._database, "joint_names", []) or [])
        experiment.add_figure("val/predictions", prediction_figure(batch, result, names, joints), self.global_step)

    @classmethod
    def from_checkpoint(cls, path: str) -> "TuningSystem":
        """Reload a tuning checkpoint (checked first: a damaged or foreign file raises :class:`CheckpointError`)."""
        read_checkpoint(path)
        return cls.load_from_checkpoint(path, map_location="cpu")

    @classmethod
    def load_from_checkpoint(cls, checkpoint_path, map_location=None, hparams_file=None, strict=None,
                             weights_only=None, **kwargs) -> "TuningSystem":
        """Lightning's ``load_from_checkpoint``, always with ``weights_only=True`` (the argument is ignored): a
        tuning checkpoint holds plain tensors only, and ``TORCH_FORCE_NO_WEIGHTS_ONLY_LOAD`` must not make a
        crafted file run code."""
        token = _LOADING.set(str(checkpoint_path))
        try:
            return super().load_from_checkpoint(checkpoint_path, map_location=map_location, hparams_file=hparams_file,
                                                strict=strict, weights_only=True, **kwargs)
        finally:
            _LOADING.reset(token)

    def tuned_values(self) -> dict[str, float]:
        """The current values as OnlineConfig fields (plain floats; ``process_noise`` per sample)."""
        return self.params.config_values()
