"""The embedded default dataset: synthetic squat, stoop and lifting trials shaped like the study's.

Every number below that is not a modelling choice was read off the real OpenCap recordings in
``../shared/data/opencap-expert1`` (one subject, 100 Hz, OpenSim coordinates). ``benchmarks/bench_datasets.py``
prints the real and the synthetic figures side by side.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch

from torchmotion.data import DataFormatError, MotionDataset, Recording, Segment

__all__ = ["paper_like", "PAPER_LIKE_JOINTS", "PHASE_SPEED_VARIANCE"]

#: Joints :func:`paper_like` can generate; the study (and the default) uses the first two.
PAPER_LIKE_JOINTS = ("arm_flex_r", "hip_flexion_r", "knee_angle_r")
#: Variance of the phase speed v = T_nom / duration over the squat and stoop demonstrations (paper, IV-B).
PHASE_SPEED_VARIANCE = 0.0038691

RATE = 100.0
N_SUBJECTS = 8
# Trials per subject and motion: 6 raw trials of 2 demonstrations, one subject with 5 -> 47 trials, 94 demos.
SQUAT_TRIALS = [6, 6, 5, 6, 6, 6, 6, 6]
STOOP_TRIALS = [6, 6, 6, 6, 6, 5, 6, 6]
# Already segmented lifts per subject: 44 to knee height + 43 to above shoulder = 87.
LIFT_KNEE = [6, 5, 6, 5, 6, 5, 6, 5]
LIFT_SHOULDER = [5, 6, 5, 6, 5, 6, 5, 5]

# Standing posture (empty-handed), degrees: squats1 hip_flexion_r 5th percentile 5.0, arm_flex_r ~8 between reps.
STAND = {"arm_flex_r": 8.0, "hip_flexion_r": 5.0, "knee_angle_r": 2.0}
# Holding the box in front raises the shoulder elevation and flexes the hip a little.
HOLD = {"arm_flex_r": 20.0, "hip_flexion_r": 3.0, "knee_angle_r": 1.0}

# Down-and-up motions: peak angle, phase of reaching the peak, phase held there (grasp/release of the box).
# Squat peaks = squats1 means (hip 104.9, arm 138.9 over 5 repetitions). The hip-flexion onset is the same for
# both motions (initial slope peak/phase^2 within 15 %); they part later: the stoop peaks lower and sooner in
# hip and shoulder, with nearly straight knees.
DOWN_UP = {
    "squat": {"arm_flex_r": (138.0, 0.45, 0.08), "hip_flexion_r": (105.0, 0.42, 0.10), "knee_angle_r": (100.0, 0.42, 0.10)},
    "stoop": {"arm_flex_r": (98.0, 0.38, 0.08), "hip_flexion_r": (88.0, 0.36, 0.10), "knee_angle_r": (22.0, 0.36, 0.10)},
}
# Nominal durations, s, onset to end of the raised-cosine motion. Measured like the real repetitions (hip flexion
# more than 2 deg over standing, which misses the slow start and end), 2.5 s reads as 2.17 s: the mean of the 10
# repetitions of squats1 + squatsAsym1 (1.89-2.43 s). The stoop is a little quicker.
NOMINAL_DURATION = {"squat": 2.5, "stoop": 2.3, "lift_knee": 1.5, "lift_shoulder": 2.6}
# Lifts start bent over the box on the ground and end with the box on the rack: (start, end, phase centre of the
# change, phase width of the change) per joint. Above-shoulder: stand up first, then raise the box.
LIFT = {
    "lift_knee": {"arm_flex_r": (55.0, 35.0, 0.5, 0.9), "hip_flexion_r": (95.0, 40.0, 0.5, 0.9), "knee_angle_r": (90.0, 35.0, 0.5, 0.9)},
    "lift_shoulder": {"arm_flex_r": (55.0, 150.0, 0.65, 0.6), "hip_flexion_r": (95.0, 8.0, 0.35, 0.6), "knee_angle_r": (90.0, 4.0, 0.35, 0.6)},
}
SUBJECT_SPEED_STD, TRIAL_SPEED_STD = 0.045, 0.043  # sqrt(0.045^2 + 0.043^2) = 0.0622 = sqrt(0.0038691)
NOISE_STD = 0.5  # white sensor noise, degrees
SWAY = 0.6  # amplitude of slow postural sway (0.15-0.4 Hz), degrees


def _rise(s: np.ndarray) -> np.ndarray:
    """0 -> 1 on [0, 1] with zero slope at both ends (raised cosine)."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(s, 0.0, 1.0))


def _bump(s: np.ndarray, peak: float, hold: float) -> np.ndarray:
    """0 at s=0, rises to 1 at ``peak``, stays until ``peak + hold``, back to 0 at s=1."""
    up = _rise(s / peak)
    down = 1.0 - _rise((s - peak - hold) / (1.0 - peak - hold))
    return np.where(s < peak, up, np.where(s <= peak + hold, 1.0, down))


def _warp(tau: np.ndarray, a1: float, a2: float) -> np.ndarray:
    """Timing shape: phase as a function of normalised time, monotone for |a1| + |a2| < 1, fixed ends."""
    return tau + a1 / np.pi * np.sin(np.pi * tau) + a2 / (2 * np.pi) * np.sin(2 * np.pi * tau)


class _Subject:
    def __init__(self, rng: np.random.Generator, joints: Sequence[str]):
        self.base = {j: STAND[j] + rng.normal(0.0, 2.5) for j in joints}
        self.gain = {j: 1.0 + rng.normal(0.0, 0.08) for j in joints}
        self.peak_shift = rng.normal(0.0, 0.025)
        self.a1, self.a2 = rng.normal(0.0, 0.12), rng.normal(0.0, 0.08)
        self.speed_z = rng.normal()


def _down_up(label, s, subject, trial, joints, holding_start, holding_end):
    """Noise-free joint angles of one squat/stoop at phases ``s``: (T, D)."""
    out = np.empty((len(s), len(joints)))
    for d, j in enumerate(joints):
        peak, p, hold = DOWN_UP[label][j]
        p = float(np.clip(p + subject.peak_shift + trial["peak_shift"], 0.25, 0.6))
        base = subject.base[j] + trial["offset"][j]
        amplitude = (peak - STAND[j]) * subject.gain[j] * trial["gain"][j]
        # holding offset: present before the rise (put-down) and/or after the fall (pick-up)
        before = HOLD[j] * holding_start * (1.0 - _rise(s / p))
        after = HOLD[j] * holding_end * _rise((s - p - hold) / (1.0 - p - hold))
        out[:, d] = base + amplitude * _bump(s, p, hold) + before + after
    return out


def _lift(label, s, subject, trial, joints):
    out = np.empty((len(s), len(joints)))
    for d, j in enumerate(joints):
        start, end, centre, width = LIFT[label][j]
        start = start + trial["offset"][j]
        end = subject.base[j] - STAND[j] + end + trial["offset"][j]
        change = (end - start) * subject.gain[j] * trial["gain"][j]
        c = centre + subject.peak_shift + trial["peak_shift"]
        out[:, d] = start + change * _rise((s - c + width / 2) / width)
    return out


def _trial_draw(rng, joints):
    return {
        "offset": {j: rng.normal(0.0, 1.5) for j in joints},
        "gain": {j: 1.0 + rng.normal(0.0, 0.04) for j in joints},
        "peak_shift": rng.normal(0.0, 0.01),
        "a1": rng.normal(0.0, 0.05),
        "a2": rng.normal(0.0, 0.04),
    }


def _phases(n: int, subject: _Subject, trial: dict) -> np.ndarray:
    a1, a2 = subject.a1 + trial["a1"], subject.a2 + trial["a2"]
    total = abs(a1) + abs(a2)
    if total > 0.6:  # keep the warp well inside monotone
        a1, a2 = a1 * 0.6 / total, a2 * 0.6 / total
    return _warp(np.linspace(0.0, 1.0, n), a1, a2)


def _noise(rng, T, D):
    t = np.arange(T) / RATE
    freq = rng.uniform(0.15, 0.4, size=D)
    sway = SWAY * np.sin(2 * np.pi * freq * t[:, None] + rng.uniform(0, 2 * np.pi, size=D))
    return sway + rng.normal(0.0, NOISE_STD, size=(T, D))


def paper_like(seed: int = 0, joints: Sequence[str] = ("arm_flex_r", "hip_flexion_r")) -> MotionDataset:
    """Synthetic squat, stoop and lifting data shaped like the study's (8 subjects, 100 Hz, OpenSim joint names).

    Contents (counts are numbers of :class:`~torchmotion.data.Segment`, i.e. demonstrations):

    - 47 raw squat trials and 47 raw stoop trials (6 per subject, 5 for S3 squat and S6 stoop). Each holds two
      demonstrations, each one down-and-up motion: rest, pick the box up, rest (0.6-3.0 s), put it down, rest.
      One trial per subject and motion starts with the box already held (put down first, then pick up).
      -> 94 ``squat`` and 94 ``stoop`` demonstrations, tagged ``pick_up`` / ``put_down``.
    - 87 lifts, already segmented (one recording = one demonstration, from box lift-off to rest on the rack):
      44 ``lift_knee`` (ground to knee height) and 43 ``lift_shoulder`` (ground to 50 cm above the shoulder).

    Generative model, per demonstration of label ``a`` (pseudo-code)::

        v = 1 + subject_z * 0.045 + trial_z * 0.043, rescaled so that Var(v) over all 188 squat/stoop demos
            = 0.0038691 (ddof=1) and mean 1 (before durations are rounded to whole samples)  # phase speed
        duration = T_nom[a] / v ; n = round(duration * 100) + 1
        s_k = tau_k + a1/pi sin(pi tau_k) + a2/(2 pi) sin(2 pi tau_k)     # true phase, tau_k = k/(n-1)
              (a1, a2: subject timing shape, std 0.12/0.08, plus trial std 0.05/0.04)
        y_k = base + gain * (peak - stand) * bump(s_k; p, hold) + holding-box offset + sway + noise
              base: subject offset (std 2.5 deg) + trial offset (1.5); gain: subject (8 %) x trial (4 %);
              p: peak phase, shifted per subject (std 0.025) and trial (0.01); noise: white 0.5 deg plus
              0.6 deg postural sway at 0.15-0.4 Hz.

    Calibration against ``opencap-expert1`` (OpenSim IK, 100 Hz):

    - ``squats1.mot`` hip_flexion_r: standing 5.0 deg (5th percentile), 5 repetition peaks 101.1-107.7 deg
      (mean 104.9) -> squat hip peak 105 at phase 0.42 (real peaks at 0.40-0.54 of the repetition, mean ~0.44).
    - ``squats1.mot`` arm_flex_r: between repetitions 4-20 deg, peaks 131.6-144.9 (mean 138.9; squatsAsym1
      92-122) -> squat 8 -> 138 deg (synthetic peaks 137.4 +- 7.4). knee_angle_r 0 -> 95-105 -> squat knee 100.
    - synthetic squat hip peaks 106.4 +- 9.4 deg (real 10 repetitions 105.4 +- 4.6; the wider spread is the
      8 subjects' variation).
    - repetition durations, measured on both with the same rule (hip flexion more than 2 deg over standing,
      ``benchmarks/bench_datasets.py``): squats1 + squatsAsym1 2.17 +- 0.18 s (10 repetitions, 1.89-2.43 s);
      synthetic squats with T_nom = 2.5 s read 2.16 +- 0.14 s (the rule misses the slow raised-cosine start and
      end); stoop T_nom = 2.3 s. Phase of the hip peak: real 0.44 +- 0.05, synthetic 0.46 +- 0.05.
    - ``STS1.mot``: seated hip flexion ~80-85, peak 100.7 deg, arm up to 77.6 deg -> lifts start bent at hip
      95 deg, arm 55 deg.
    - stoop (no real recording here): hip peak 88, shoulder 98, knee 22 deg: same hip onset as the squat
      (raised-cosine rise, initial slope 105/0.42^2 vs 88/0.36^2 deg per phase^2, within 15 %), so the
      motions look alike during the first ~15 % and part later (shoulder 138 vs 98 at the peak).

    Ground truth: ``Segment(start, end, label, tag, speed)`` with ``speed = T_nom / duration``,
    ``Recording.phase`` the true phase (NaN in rests), ``Recording.meta["box_held_at_start"]``, and
    ``MotionDataset.meta`` holding ``nominal_durations`` and ``phase_speed_variance``.

    Args:
        seed: everything is drawn from ``numpy.random.default_rng(seed)``; same seed, same data.
        joints: a subset of :data:`PAPER_LIKE_JOINTS`, in the order wanted.

    Returns:
        The dataset (values float32 degrees, times float64 seconds).

    Shape:
        each recording ``values (T, D)`` with D = ``len(joints)``.

    Example:
        >>> data = paper_like(seed=0)
        >>> data.counts()
        {'lift_knee': 44, 'lift_shoulder': 43, 'squat': 94, 'stoop': 94}
    """
    joints = tuple(joints)
    unknown = [j for j in joints if j not in PAPER_LIKE_JOINTS]
    if unknown or not joints:
        raise DataFormatError(f"paper_like: unknown joints {unknown}; available: {', '.join(PAPER_LIKE_JOINTS)}")
    rng = np.random.default_rng(seed)
    subjects = [_Subject(rng, PAPER_LIKE_JOINTS) for _ in range(N_SUBJECTS)]
    # Draw every trial's parameters first, so that the speeds can be standardised over the whole set.
    plans = []
    for label, trials in (("squat", SQUAT_TRIALS), ("stoop", STOOP_TRIALS)):
        for i, n_trials in enumerate(trials):
            held = int(rng.integers(n_trials))
            for k in range(n_trials):
                trial = _trial_draw(rng, PAPER_LIKE_JOINTS)
                rests = (rng.uniform(1.0, 2.0), rng.uniform(0.6, 3.0), rng.uniform(1.0, 2.0))
                plans.append((label, i, k, k == held, trial, rests, rng.normal(size=2)))
    z = np.array([[subjects[p[1]].speed_z, *p[6]] for p in plans])  # subject z, trial z per demo (2 demos)
    raw = np.concatenate([1 + SUBJECT_SPEED_STD * z[:, 0] + TRIAL_SPEED_STD * z[:, 1],
                          1 + SUBJECT_SPEED_STD * z[:, 0] + TRIAL_SPEED_STD * z[:, 2]])
    speeds = 1 + (raw - raw.mean()) * math.sqrt(PHASE_SPEED_VARIANCE) / raw.std(ddof=1)
    speeds = speeds.reshape(2, -1).T

    columns = [PAPER_LIKE_JOINTS.index(j) for j in joints]
    recordings = []
    for (label, i, k, held, trial, rests, _), v in zip(plans, speeds):
        subject = subjects[i]
        order = [("put_down", True, False), ("pick_up", False, True)] if held else [("pick_up", False, True), ("put_down", True, False)]
        pieces, segments, phase_pieces, cursor = [], [], [], 0
        for d, (tag, hold_start, hold_end) in enumerate(order):
            rest = int(round(rests[d] * RATE))
            posture = _down_up(label, np.zeros(1), subject, trial, PAPER_LIKE_JOINTS, hold_start, hold_start)
            pieces.append(np.repeat(posture, rest, axis=0))
            phase_pieces.append(np.full(rest, np.nan))
            cursor += rest
            n = int(round(NOMINAL_DURATION[label] / v[d] * RATE)) + 1
            s = _phases(n, subject, trial)
            pieces.append(_down_up(label, s, subject, trial, PAPER_LIKE_JOINTS, hold_start, hold_end))
            phase_pieces.append(s)
            speed = NOMINAL_DURATION[label] / ((n - 1) / RATE)
            segments.append(Segment(cursor, cursor + n, label, tag=tag, speed=speed))
            cursor += n
        rest = int(round(rests[2] * RATE))
        final_hold = order[-1][2]
        pieces.append(np.repeat(_down_up(label, np.ones(1), subject, trial, PAPER_LIKE_JOINTS, final_hold, final_hold), rest, axis=0))
        phase_pieces.append(np.full(rest, np.nan))
        recordings.append(_recording(rng, pieces, phase_pieces, columns, joints, i, f"{label}_{k + 1:02d}", segments,
                                     {"box_held_at_start": held}))

    for label, counts in (("lift_knee", LIFT_KNEE), ("lift_shoulder", LIFT_SHOULDER)):
        for i, n_trials in enumerate(counts):
            for k in range(n_trials):
                trial = _trial_draw(rng, PAPER_LIKE_JOINTS)
                v = 1 + SUBJECT_SPEED_STD * subjects[i].speed_z + TRIAL_SPEED_STD * rng.normal()
                n = int(round(NOMINAL_DURATION[label] / v * RATE)) + 1
                s = _phases(n, subjects[i], trial)
                tag = "ground_to_knee" if label == "lift_knee" else "ground_to_above_shoulder"
                segment = Segment(0, n, label, tag=tag, speed=NOMINAL_DURATION[label] / ((n - 1) / RATE))
                recordings.append(_recording(rng, [_lift(label, s, subjects[i], trial, PAPER_LIKE_JOINTS)], [s], columns,
                                             joints, i, f"{label}_{k + 1:02d}", [segment], {"box_held_at_start": True}))
    meta = {
        "seed": seed,
        "nominal_durations": dict(NOMINAL_DURATION),
        "phase_speed_variance": PHASE_SPEED_VARIANCE,
        "noise_std": NOISE_STD,
    }
    return MotionDataset("paper_like", recordings, meta)


def _recording(rng, pieces, phase_pieces, columns, joints, subject_index, trial, segments, meta):
    clean = np.concatenate(pieces)
    values = clean + _noise(rng, clean.shape[0], clean.shape[1])
    T = values.shape[0]
    return Recording(
        times=torch.arange(T, dtype=torch.float64) / RATE,
        values=torch.from_numpy(values[:, columns]).float(),
        joint_names=joints,
        rate=RATE,
        subject=f"S{subject_index + 1}",
        trial=trial,
        segments=segments,
        phase=torch.from_numpy(np.concatenate(phase_pieces)),
        source=f"paper_like:S{subject_index + 1}/{trial}",
        meta=meta,
    )
