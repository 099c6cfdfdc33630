"""Every knob of the online predictor in one dataclass (filled by the CLI and the YAML configs)."""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import torch

from torchmotion.functional.phase_filter import DEFAULT_P0, DEFAULT_V0

__all__ = ["OnlineConfig", "ONSET_METHODS", "PHASE_METHODS", "ONSET_ROWS", "ONSET_POSTURES"]

ONSET_METHODS = ("dtw", "soft_dtw")
PHASE_METHODS = ("belief", "iekf_paper", "iekf", "mhe")
ONSET_ROWS = ("staggered", "window", "spring")
ONSET_POSTURES = ("relative", "absolute")


@dataclass
class OnlineConfig:
    """Configuration of :class:`~torchmotion.online.MotionPredictor` (paper defaults).

    Attributes:
        window: ``X``, observations in the onset query (30).
        every: run the onset test every this many valid samples while idle (10).
        q_deg: ``q``, tolerated mean deviation per joint in the data's units (the study's 8 degrees); used when
            ``q_spread`` is None (the ``paper_study`` config).
        q_spread: ``q`` per joint as this multiple of the database's spread between demonstrations in that joint
            (:attr:`ModelTables.joint_spread`: the models' marginal std averaged over phase and models), so that
            one config works in degrees, radians or standardised units (1.1: 32 / 9.4 degrees on the recalibrated
            paper-like arm / hip, whose spreads are 28.7 / 8.6). All 8 folds of the quick paper run, 64 onsets: 1.1
            finds 92.2 %, 1.6 and 2.2 find 96.9 %, no false positives either way, intent and MAE alike or slightly
            better; 1.6 is not the default yet: with it, tests/reliability/test_fuzz.py's float32 run flags stream
            0's NIS in the large batch 1.4e-5 relative from its small batch (over the float32 tolerance 1.3e-6).
            ``r3 = 2 X ||q||^2`` (see :meth:`r3`).
        r1_fraction, r2_fraction: ``r1 = r1_fraction X`` (2/3), ``r2 = r2_fraction X`` (24/30).
        onset_posture: what the onset DTW compares: ``"relative"`` (default): each sample less the stream's sample
            ``window`` samples before, against each model's mean less its mean as many samples before (its first
            posture early on), an offset-free signal that a subsequence match may align anywhere, so that a person
            who stands or holds the arm differently from the training subjects (a rest posture 35-45 degrees off
            the models' on two of the 8 paper-like subjects) is still detected; ``"absolute"``: the samples
            against the models' means, as in the study (the ``paper_study`` config).
        onset_min_displacement: with ``onset_posture="relative"``, the rule is tested only when some joint has moved
            at least this many of its spreads (``ModelTables.joint_spread``) from its sample ``window`` samples
            before (0.25: 3.5 times the paper-like data's noise, a tenth of what a real onset's window moves). A
            model whose mean barely moves in its first samples (a knee lift, seen at the arm and the hip, moves
            0.05 / 0.5 spreads in its first 30) matches any stream that barely moves as soon as displacements are
            compared: a squat in radians against a degrees database moves 0.03-0.2 spreads and was taken for a
            knee lift in 17 of 20 streams at 0.1, in none at 0.25 (tests/reliability/test_documented_behaviour.py).
            All 8 paper-like folds: 188 of 188 onsets found at 0 and 0.25, 185 at 0.5.
        onset: ``"dtw"`` (the paper's hard rule) or ``"soft_dtw"`` (differentiable expected onset).
        gamma: soft-DTW temperature (squared degrees), trainable.
        onset_rows: how the windowed DTW is kept up to date, one update per sample:
            ``"staggered"`` (default, hard DTW): ``X / every`` SPRING rows restarted in turn, exactly the
            windowed DTW at every evaluation (needs ``every`` to divide ``X``);
            ``"window"``: one DP row per start of the window, exact at every sample (needed by soft-DTW);
            ``"spring"``: SPRING's single row with a window check on the start (cheapest; misses matches
            whose best path starts before the window, see tests/online/test_onset.py).
        phase: ``"belief"`` (a grid posterior per model over the motion's time origin and phase speed, updated every
            sample: :mod:`torchmotion.functional.phase_belief`; intent marginalises it), ``"iekf_paper"`` (the
            study's IEKF on the speed with the clock started at the detected onset; ``"iekf"`` is the same) or
            ``"mhe"`` (moving horizon of ``mhe_horizon`` observations, clock from the onset).
        process_noise: IEKF ``Q`` per step, trainable.
        initial_speed, initial_variance: ``v0`` (1) and ``P0`` (0.0038691).
        noise_scale: multiplier of ``R = sigma_avg^2 I``, trainable.
        iekf_tol, iekf_max_iter: stopping rule of the IEKF (1e-6, 200). With the models' prior means (the
            default) the predictor finds the IEKF's fixed point exactly in its piecewise-linear tables
            (``iekf_phase_update_table``: no tolerance; at most ``iekf_max_iter`` search passes, three needed);
            the tolerance applies to the iterated update with the conditioned mean.
        phase_uses_conditioned_mean: ``h`` of the selected model uses its conditioned ``mu_x`` (DESIGN.md 4
            says so). Off by default: the conditioned mean is fitted to the very samples the filter then
            reads the phase from, and on the model's own mean played at 0.8x the phase stalls at 0.97
            instead of reaching 1 (with the prior mean it ends within 1 % at 0.8x, 1x and 1.25x).
        mhe_horizon: observations in the MHE horizon (10).
        conditioning_noise: ``rho_cond^2`` (0.001), trainable.
        observation_noise_scale: multiplier of every model's observation noise ``Sigma_y`` in the belief, intent,
            conditioning and prediction (1.0), trainable.

    The noise parameters (``process_noise``, ``noise_scale``, ``conditioning_noise``, ``initial_variance``, ``gamma``,
    ``observation_noise_scale``, ``belief_obs_weight``) are the *initial values* of the predictor's
    :class:`~torchmotion.online.params.OnlineParameters` (``predictor.params``), which the step reads and tuning
    learns; ``process_noise`` here is per sample at the stream rate (the parameter's value is per second).
        conditioning_every: condition whenever the phase crosses a multiple of this (0.05).
        max_intent_obs: at most this many observations, spread evenly, for the intent (30).
        horizon: seconds ahead of the predicted mean and std in every step's output (0.25).
        end_phase: the motion ends when the selected model's phase reaches this (1.0, within 1e-6).
        max_duration_factor: a motion still running after this many times the selected model's ``T_nom``
            ends (a stream that stops mid-motion, or a phase estimate that stalls short of 1 because the
            motion ends in a posture the model's mean does not reach, returns to idle). 1.25 covers phase
            speeds down to 0.8 (the study's speeds have a standard deviation of 0.062); 1.5 kept a pick-up
            whose phase stalled at 0.93 running into the put-down that followed it, which was then missed.
        grid_size: phase-grid points of the interpolation tables (hot path, linear interpolation); an integer
            from 2 up.
        belief_origin_min, belief_origin_max, belief_origin_step: the belief's time origins, in samples after the
            detected onset (-40 .. 10 by 2: the detection is 10-13 samples late on average, reports/paper/DIAGNOSIS.md).
        belief_speed_min, belief_speed_max, belief_n_speed: its phase speeds (0.7 .. 1.4, 29 of them), under the
            prior ``N(initial_speed, initial_variance)``.
        belief_obs_weight: the weight of each sample's log-likelihood in the belief (0.1: a temperature, since
            consecutive samples are far from independent given the phase; at 1 the belief is overconfident and its
            mean is its mode: MAE at 50 % 5.6 / 5.2 against 3.7 / 3.8 degrees, PPCA / ProMP, quick paper run).
        belief_intent_points: 0 (default): the intent is the belief's own evidence, each model's per-sample
            likelihood summed over its grid (log-sum-exp of the log-weights); K > 0: each model's eq. 4 joint density
            of at most ``max_intent_obs`` samples from the earliest origin on, marginalised over its belief's K most
            probable grid points. Quick paper run on the recalibrated paper_like, all 8 folds (max 4 recordings),
            intent at 20 / 50 / 80 %: 0 points 50.8 / 83.1 / 86.4 % (PPCA), 57.6 / 83.1 / 83.1 % (ProMP); 32 points
            61.0 / 71.2 / 79.7, 40.7 / 57.6 / 66.1; iekf_paper 55.9 / 76.3 / 79.7, 50.8 / 78.0 / 64.4.
        belief_forecast_points: the forecast (:meth:`MotionPredictor.predict`) is the mixture over this many of the
            selected model's most probable grid points (8), each conditioned eq. 4 at its own phases.
        band_knots, band_scale, band_growth: the forecast's band parameter (:mod:`torchmotion.online.bands`): each
            forecast component's std times ``a(p) (1 + b(p) tau)``, ``p`` the selected model's progress at the
            forecast, ``tau`` seconds ahead, ``a`` (``band_scale``) and ``b`` (``band_growth``, per second) piecewise
            linear between the progress ``band_knots``. Only :meth:`MotionPredictor.predict` /
            ``predict_remaining`` read them (never intent, phase or conditioning). Empty (default): the identity.
            The evaluation's ``calibrate:`` block fits them on a held-out subject
            (:mod:`torchmotion.evaluation.calibration`).
    """

    window: int = 30
    every: int = 10
    q_deg: float = 8.0
    q_spread: float | None = 1.1
    r1_fraction: float = 2.0 / 3.0
    r2_fraction: float = 24.0 / 30.0
    onset_posture: str = "relative"
    onset_min_displacement: float = 0.25
    onset: str = "dtw"
    gamma: float = 10.0
    onset_rows: str = "staggered"
    phase: str = "belief"
    # Q per 10 ms step. The phase speed of one motion is a constant drawn once (its spread is P0), so the
    # random walk over a whole motion (~250 steps) should add no more than about P0: Q ~ P0 / 250.
    # 1e-4 let v drift to 0 on amplitude mismatch (IEKF success 37-50 % on paper_like; 100 % at 1.5e-5,
    # see the note on issue 5 and reports/paper).
    process_noise: float = 1.5e-5
    initial_speed: float = DEFAULT_V0
    initial_variance: float = DEFAULT_P0
    noise_scale: float = 1.0
    iekf_tol: float = 1e-6
    iekf_max_iter: int = 200
    phase_uses_conditioned_mean: bool = False
    mhe_horizon: int = 10
    conditioning_noise: float = 0.001
    conditioning_every: float = 0.05
    observation_noise_scale: float = 1.0
    max_intent_obs: int = 30
    horizon: float = 0.25
    end_phase: float = 1.0
    max_duration_factor: float = 1.25
    grid_size: int = 1001
    belief_origin_min: float = -40.0
    belief_origin_max: float = 10.0
    belief_origin_step: float = 2.0
    belief_speed_min: float = 0.7
    belief_speed_max: float = 1.4
    belief_n_speed: int = 29
    belief_obs_weight: float = 0.1
    belief_intent_points: int = 0
    belief_forecast_points: int = 8
    band_knots: tuple = ()
    band_scale: tuple = ()
    band_growth: tuple = ()

    def __post_init__(self) -> None:
        for name, allowed in (("onset", ONSET_METHODS), ("phase", PHASE_METHODS), ("onset_rows", ONSET_ROWS),
                              ("onset_posture", ONSET_POSTURES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"OnlineConfig.{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.onset == "soft_dtw" and self.onset_rows != "window":
            if self.onset_rows == "staggered":  # the default for hard DTW: switch silently to the soft-capable rows
                self.onset_rows = "window"
            else:
                raise ValueError("OnlineConfig: onset='soft_dtw' needs onset_rows='window' (SPRING is hard DTW only)")
        for name in ("window", "every", "iekf_max_iter", "mhe_horizon", "max_intent_obs"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"OnlineConfig.{name} must be a positive integer, got {value!r}")
        if self.onset_rows == "staggered" and self.window % self.every != 0:
            raise ValueError(f"OnlineConfig: onset_rows='staggered' needs every ({self.every}) to divide window "
                             f"({self.window}); use onset_rows='window'")
        # every number finite (an inf timeout never fires, a NaN q never matches an onset: nothing would say so),
        # in the range where the rule it enters can still act
        ranges = {name: (0.0, False, None) for name in (
            "gamma", "process_noise", "initial_variance", "noise_scale", "conditioning_noise", "conditioning_every",
            "max_duration_factor", "q_deg", "initial_speed", "observation_noise_scale", "belief_obs_weight")}  # > 0
        # (r1 and r2 below 0 admit every start and end: the generic rule, see onset._staggered)
        ranges.update(iekf_tol=(0.0, True, None), horizon=(0.0, True, None), onset_min_displacement=(0.0, True, None),
                      r2_fraction=(None, True, None),
                      r1_fraction=(None, True, 1.0),  # an onset needs i2 - i1 > r1 inside a window of X samples
                      end_phase=(0.0, False, 1.0))  # phases run in [0, 1]
        for name, (lo, lo_ok, hi) in ranges.items():
            value = getattr(self, name)
            try:
                x = float(value)
            except (TypeError, ValueError):
                x = float("nan")
            hi_ok = name == "end_phase"
            fine = (not isinstance(value, (bool, str, bytes)) and math.isfinite(x)
                    and (lo is None or (x >= lo if lo_ok else x > lo))
                    and (hi is None or (x <= hi if hi_ok else x < hi)))
            if not fine:
                if lo is None:
                    allowed = "" if hi is None else f" < {hi:g}"
                elif hi is None:
                    allowed = f" {'>=' if lo_ok else '>'} {lo:g}"
                else:
                    allowed = f" in {'[' if lo_ok else '('}{lo:g}, {hi:g}{']' if hi_ok else ')'}"
                raise ValueError(f"OnlineConfig.{name} must be a finite number{allowed}, got {value!r}")
        for name in ("belief_n_speed", "belief_forecast_points"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
                raise ValueError(f"OnlineConfig.{name} must be a positive integer, got {value!r}")
        value = self.belief_intent_points
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
            raise ValueError(f"OnlineConfig.belief_intent_points must be an integer >= 0, got {value!r}")
        if self.q_spread is not None and not (isinstance(self.q_spread, (int, float)) and not isinstance(self.q_spread, bool)
                                              and math.isfinite(float(self.q_spread)) and float(self.q_spread) > 0):
            raise ValueError(f"OnlineConfig.q_spread must be None or a finite number > 0, got {self.q_spread!r}")
        from torchmotion.online.bands import check_bands

        check_bands(self.band_knots, self.band_scale, self.band_growth)
        self.band_knots, self.band_scale, self.band_growth = (
            tuple(float(x) for x in v) for v in (self.band_knots, self.band_scale, self.band_growth))
        # any grid of at least 2 points runs (the IEKF's table search clamps its windows to the grid)
        G = self.grid_size
        if isinstance(G, bool) or not isinstance(G, numbers.Integral) or G < 2:
            raise ValueError(f"OnlineConfig.grid_size must be an integer >= 2 (any size from 2 up runs; the default "
                             f"is 1001), got {G!r}")

    @property
    def r1(self) -> float:
        return self.r1_fraction * self.window

    @property
    def r2(self) -> float:
        return self.r2_fraction * self.window

    def r3(self, n_joints: int, joint_spread=None) -> float:
        """``r3 = 2 X ||q||^2`` with ``q_d = q_spread joint_spread_d`` (``q_deg`` for each of ``n_joints`` joints
        when ``q_spread`` is None or no spread is given).

        The study writes ``r3 = X ||q||^2`` and says it "models an average difference of 8 deg ... at every time
        step". Its DTW (symmetric2) weights every diagonal step twice, so a constant deviation ``q`` over ``X``
        matched samples costs ``(2X - 1) ||q||^2``: with ``X ||q||^2`` the rule tolerated only 5.7 deg and
        missed 13 % of the paper-like onsets, all put-down motions (benchmarks/diagnose_gaps.py,
        reports/paper/DIAGNOSIS.md). The factor 2 keeps the stated meaning of ``q``.
        """
        if self.q_spread is not None and joint_spread is not None:
            return 2.0 * self.window * float((torch.as_tensor(joint_spread, dtype=torch.float64) ** 2).sum()) \
                * float(self.q_spread) ** 2
        return 2.0 * self.window * n_joints * self.q_deg**2

    @property
    def n_conditioning(self) -> int:
        """How many conditioning observations a motion gets (20 at 5 %)."""
        return int(round(1.0 / self.conditioning_every))

    def replace(self, **changes) -> "OnlineConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
