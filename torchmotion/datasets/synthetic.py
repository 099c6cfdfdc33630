"""The embedded default dataset: synthetic squat, stoop and lifting trials shaped like the study's.

Every number below that is not a modelling choice was read off the real OpenCap recordings in
``../shared/data/opencap-expert1`` (one subject, 100 Hz, OpenSim coordinates), measured with
:mod:`torchmotion.datasets.realism`; ``benchmarks/dataset_realism.py`` prints the real and the synthetic figures
side by side (and draws ``reports/paper/fig_data_realism.png``), ``tests/datasets/test_dataset_realism.py`` keeps
them inside their target ranges.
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

# Standing posture (empty-handed), degrees: squats1 hip_flexion_r 5th percentile 5.0, arm_flex_r 4-20 between reps.
STAND = {"arm_flex_r": 8.0, "hip_flexion_r": 5.0, "knee_angle_r": 2.0}
# Holding the box in front raises the shoulder elevation and flexes the hip a little.
HOLD = {"arm_flex_r": 20.0, "hip_flexion_r": 3.0, "knee_angle_r": 1.0}

# Down-and-up motions: peak angle, phase of reaching the peak, phase held there (grasp/release of the box).
# Squat peaks: hip = squats1 mean 104.9; arm = squats1 + squatsAsym1 mean 125.6 (the measured peak of a
# repetition sits ~3 deg over the nominal one: timing and noise spread it). The hip-flexion onset is the same for
# both motions (hip at 20 % of the motion 70 vs 67 deg, initial slope within 5 %); they part later: the stoop
# peaks lower and sooner in hip and shoulder, with nearly straight knees.
DOWN_UP = {
    "squat": {"arm_flex_r": (126.0, 0.42, 0.06), "hip_flexion_r": (105.0, 0.41, 0.06), "knee_angle_r": (100.0, 0.41, 0.06)},
    "stoop": {"arm_flex_r": (88.0, 0.36, 0.06), "hip_flexion_r": (88.0, 0.35, 0.06), "knee_angle_r": (22.0, 0.35, 0.06)},
}
# Nominal durations, s, labelled onset to labelled end. The real repetitions (hip moving faster than 15 deg/s,
# torchmotion.datasets.realism) last 2.17 +- 0.13 s (10 repetitions of squats1 + squatsAsym1, 1.97-2.50 s).
NOMINAL_DURATION = {"squat": 2.2, "stoop": 2.05, "lift_knee": 1.5, "lift_shoulder": 2.6}
# Lifts start bent over the box on the ground and end with the box on the rack: (start, end, phase centre of the
# change, phase width of the change) per joint. Above-shoulder: stand up first, then raise the box.
LIFT = {
    "lift_knee": {"arm_flex_r": (55.0, 35.0, 0.5, 0.9), "hip_flexion_r": (95.0, 40.0, 0.5, 0.9), "knee_angle_r": (90.0, 35.0, 0.5, 0.9)},
    "lift_shoulder": {"arm_flex_r": (55.0, 150.0, 0.65, 0.6), "hip_flexion_r": (95.0, 8.0, 0.35, 0.6), "knee_angle_r": (90.0, 4.0, 0.35, 0.6)},
}
SUBJECT_SPEED_STD, TRIAL_SPEED_STD = 0.045, 0.043  # sqrt(0.045^2 + 0.043^2) = 0.0622 = sqrt(0.0038691)

# Shape of a down-and-up: the rise leaves rest abruptly (velocity at the onset RISE_START x its peak, the peak
# velocity at 30 % of the rise, then a long slowing into the peak), as the real hip does (its velocity peaks at
# ~0.1 of the repetition, ~0.25 of the rise, and is already 15-30 deg/s where the motion becomes visible).
# The fall ends with FALL_END_SPEED x its peak velocity and settles into the rest exponentially (the real hip ends
# a repetition ~4 deg over standing and drifts down during the rest).
RISE_EXPONENT, RISE_START = 3.0, 0.01
FALL_TRUNCATION = 0.07  # sin(pi * 0.07) = 0.22: end velocity over peak velocity of the fall
# Variation, std per joint (arm, hip, knee) or shared. Within a subject (per trial, and per demonstration inside a
# trial) it reproduces the real subject's repetition spread (arm 18.7, hip 7.9 deg, mean over the motion).
# Between subjects the same kinds of terms, scaled so that pooled over the 8 subjects the spread is ~1.8x the
# within-subject one for both joints (the middle of 1.5-2x: people differ clearly more than one person's
# repetitions, as in the study, without one subject's motions reading as another's): the arm's own terms 1.9x,
# the hip's, knee's and the shared timing 1.3x. One scale for all (1.8x) gave the hip 2.2x and the arm 1.9x: the
# hip's spread is mostly its posture offset, which pools fully, the arm's partly its bell width, whose
# between-subject term stays small (BETWEEN_ARM_WARP).
WITHIN = {"offset": (9.0, 2.5, 2.5), "gain": (0.12, 0.06, 0.06), "peak_shift": 0.035, "arm_shift": 0.05,
          "arm_warp": 0.45, "a1": 0.17, "a2": 0.10,
          "demo_offset": (2.0, 0.8, 0.8), "demo_gain": (0.04, 0.02, 0.02), "demo_shift": 0.015}
BETWEEN_SCALE = {"arm": 1.9, "hip_knee": 1.3, "timing": 1.3}
BETWEEN_ARM_WARP = 0.25  # a wider squeeze of the arm's bell than this reads as a plateau, not as a person
_ARM, _REST = BETWEEN_SCALE["arm"], BETWEEN_SCALE["hip_knee"]
BETWEEN = {"offset": tuple(k * x for k, x in zip((_ARM, _REST, _REST), WITHIN["offset"])),
           "gain": tuple(k * x for k, x in zip((_ARM, _REST, _REST), WITHIN["gain"])),
           "arm_shift": _ARM * WITHIN["arm_shift"], "arm_warp": BETWEEN_ARM_WARP,
           **{key: BETWEEN_SCALE["timing"] * WITHIN[key] for key in ("peak_shift", "a1", "a2")}}
SETTLE = (0.05, 0.02)  # the fall stops this fraction (mean, std) of the amplitude over rest, then settles
NOISE_STD = 0.07  # white sensor noise, degrees (the real files: 0.05-0.075 by the same robust estimate)
SWAY = 1.2  # amplitude of each of two slow postural sway components (0.2-0.8 Hz), degrees
MIDDLE_REST = (0.3, 3.0)  # rest between the two demonstrations of a trial, s, log-uniform
OUTER_REST = (1.0, 2.0)  # rest before the first and after the last demonstration, s, uniform


def _rise(s: np.ndarray) -> np.ndarray:
    """0 -> 1 on [0, 1] with zero slope at both ends (raised cosine); the lifts' change of posture."""
    return 0.5 - 0.5 * np.cos(np.pi * np.clip(s, 0.0, 1.0))


def _abrupt_rise(u: np.ndarray) -> np.ndarray:
    """0 -> 1 on [0, 1] with velocity (u + c)(1 - u)^(b - 1): non-zero at 0 (abrupt onset), zero at 1."""
    w = 1.0 - np.clip(u, 0.0, 1.0)
    b, c = RISE_EXPONENT, RISE_START
    return ((1 + c) * (1 - w**b) / b - (1 - w ** (b + 1)) / (b + 1)) / ((1 + c) / b - 1 / (b + 1))


def _truncated_fall(u: np.ndarray) -> np.ndarray:
    """0 -> 1 on [0, 1], zero slope at 0, still moving at 1 (a raised cosine cut at 1 - FALL_TRUNCATION)."""
    a = np.pi * (1.0 - FALL_TRUNCATION)
    return (1.0 - np.cos(a * np.clip(u, 0.0, 1.0))) / (1.0 - np.cos(a))


def _bump(s: np.ndarray, peak: float, hold: float, settle: float) -> np.ndarray:
    """0 at s=0, rises to 1 at ``peak``, stays until ``peak + hold``, falls to ``settle`` at s=1."""
    up = _abrupt_rise(s / peak)
    down = 1.0 - (1.0 - settle) * _truncated_fall((s - peak - hold) / (1.0 - peak - hold))
    return np.where(s < peak, up, np.where(s <= peak + hold, 1.0, down))


def _warp(tau: np.ndarray, a1: float, a2: float) -> np.ndarray:
    """Timing shape: phase as a function of normalised time, monotone for |a1| + |a2| < 1, fixed ends."""
    return tau + a1 / np.pi * np.sin(np.pi * tau) + a2 / (2 * np.pi) * np.sin(2 * np.pi * tau)


def _normal(rng, std) -> dict:
    return {j: rng.normal(0.0, s) for j, s in zip(PAPER_LIKE_JOINTS, std)}


class _Subject:
    """Between-subject terms: posture offsets, amplitude gains, timing of the peak (the arm's on its own) and
    timing shape, speed; from one row ``z`` of the cohort's standardised normal draws (:func:`_cohort`)."""

    N_TERMS = 12

    def __init__(self, z: np.ndarray):
        z = iter(z)
        self.base = {j: STAND[j] + s * next(z) for j, s in zip(PAPER_LIKE_JOINTS, BETWEEN["offset"])}
        self.gain = {j: 1.0 + s * next(z) for j, s in zip(PAPER_LIKE_JOINTS, BETWEEN["gain"])}
        shift, arm = BETWEEN["peak_shift"] * next(z), BETWEEN["arm_shift"] * next(z)
        self.peak_shift = {j: shift + (arm if j == "arm_flex_r" else 0.0) for j in PAPER_LIKE_JOINTS}
        self.a1, self.a2 = BETWEEN["a1"] * next(z), BETWEEN["a2"] * next(z)
        self.arm_warp = BETWEEN["arm_warp"] * next(z)
        self.speed_z = next(z)


# Columns of a subject's z (the order _Subject reads them), grouped by the joint whose spread they make: the
# shared timing terms first, then the joint's own offset and gain (and for the arm its own timing).
_SHARED_TIMING = (6, 8, 9)  # peak_shift, a1, a2
_JOINT_TERMS = ((0, 3, 7, 10), (1, 4), (2, 5))  # arm: offset, gain, arm_shift, arm_warp; hip; knee
_SPEED = 11


def _cohort(rng: np.random.Generator) -> list[_Subject]:
    """The 8 subjects, with each between-subject term balanced over the cohort, as the phase speeds are.

    With 8 people, raw normal draws would make the cohort's spread the luck of the seed: over seeds 0-7 the
    pooled / within-subject spread of the arm ran 1.3-2.6x and its mean peak 90-143 deg, mostly because a sample
    of 8 correlates a joint's offset and gain by +-0.5 (which adds to or cancels at the peak). So every term is
    centred and scaled to std 1 over the cohort, and the terms that shape one joint are made uncorrelated
    (Gram-Schmidt, elementwise sums: no BLAS in the generator): the designed spread is the spread of every cohort.
    """
    z = rng.normal(size=(N_SUBJECTS, _Subject.N_TERMS))
    z = z - z.mean(0)
    done: list[int] = []

    def orthonormalise(column: int, against) -> None:
        for other in against:
            z[:, column] -= (z[:, column] * z[:, other]).sum() / N_SUBJECTS * z[:, other]
        z[:, column] /= math.sqrt((z[:, column] ** 2).sum() / N_SUBJECTS)
        done.append(column)

    for column in _SHARED_TIMING:
        orthonormalise(column, list(done))
    for terms in _JOINT_TERMS:
        for k, column in enumerate(terms):
            orthonormalise(column, [*_SHARED_TIMING, *terms[:k]])
    orthonormalise(_SPEED, [])
    return [_Subject(row) for row in z]


def _trial_draw(rng) -> dict:
    """Within-subject terms of one trial, and of each of its two demonstrations."""
    trial = {"offset": _normal(rng, WITHIN["offset"]), "gain": {j: 1.0 + g for j, g in _normal(rng, WITHIN["gain"]).items()},
             "peak_shift": rng.normal(0.0, WITHIN["peak_shift"]), "arm_shift": rng.normal(0.0, WITHIN["arm_shift"]),
             "arm_warp": rng.normal(0.0, WITHIN["arm_warp"]),
             "a1": rng.normal(0.0, WITHIN["a1"]),
             "a2": rng.normal(0.0, WITHIN["a2"])}
    trial["demos"] = [{"offset": _normal(rng, WITHIN["demo_offset"]),
                       "gain": {j: 1.0 + g for j, g in _normal(rng, WITHIN["demo_gain"]).items()},
                       "peak_shift": rng.normal(0.0, WITHIN["demo_shift"]),
                       "settle": float(np.clip(rng.normal(*SETTLE), 0.005, 0.1))} for _ in range(2)]
    return trial


def _down_up(label, s, subject, trial, demo, joints, holding_start, holding_end):
    """Noise-free joint angles of one squat/stoop at phases ``s``: (T, D)."""
    out = np.empty((len(s), len(joints)))
    # the arm keeps its own timing between the common onset and end (shoulder and hip are not locked together)
    arm_warp = float(np.clip(subject.arm_warp + trial["arm_warp"], -0.6, 0.6))
    for d, j in enumerate(joints):
        peak, p, hold = DOWN_UP[label][j]
        s_j = _warp(s, 0.0, arm_warp) if j == "arm_flex_r" else s
        shift = subject.peak_shift[j] + trial["peak_shift"] + demo["peak_shift"]
        p = float(np.clip(p + shift + (trial["arm_shift"] if j == "arm_flex_r" else 0.0), 0.25, 0.6))
        base = subject.base[j] + trial["offset"][j] + demo["offset"][j]
        amplitude = (peak - STAND[j]) * subject.gain[j] * trial["gain"][j] * demo["gain"][j]
        # holding offset: present before the rise (put-down) and/or after the fall (pick-up)
        before = HOLD[j] * holding_start * (1.0 - _abrupt_rise(s_j / p))
        after = HOLD[j] * holding_end * _truncated_fall((s_j - p - hold) / (1.0 - p - hold))
        out[:, d] = base + amplitude * _bump(s_j, p, hold, demo["settle"]) + before + after
    return out


def _posture(subject, trial, demo, holding) -> np.ndarray:
    """Standing at rest, holding the box or not: (1, D) over PAPER_LIKE_JOINTS."""
    return np.array([[subject.base[j] + trial["offset"][j] + demo["offset"][j] + HOLD[j] * holding
                      for j in PAPER_LIKE_JOINTS]])


def _lift(label, s, subject, trial, joints):
    out = np.empty((len(s), len(joints)))
    for d, j in enumerate(joints):
        start, end, centre, width = LIFT[label][j]
        start = start + trial["offset"][j]
        end = subject.base[j] - STAND[j] + end + trial["offset"][j]
        change = (end - start) * subject.gain[j] * trial["gain"][j]
        c = centre + subject.peak_shift[j] + trial["peak_shift"]
        out[:, d] = start + change * _rise((s - c + width / 2) / width)
    return out


def _phases(n: int, subject: _Subject, trial: dict) -> np.ndarray:
    a1, a2 = subject.a1 + trial["a1"], subject.a2 + trial["a2"]
    total = abs(a1) + abs(a2)
    if total > 0.6:  # keep the warp well inside monotone
        a1, a2 = a1 * 0.6 / total, a2 * 0.6 / total
    return _warp(np.linspace(0.0, 1.0, n), a1, a2)


def _settling(T: int, ends: Sequence[int], motions: Sequence[np.ndarray], rests: Sequence[np.ndarray]) -> np.ndarray:
    """After each down-and-up the joints settle from where the fall stopped onto the rest posture, exponentially,
    with the fall's own final velocity (so position and velocity run on continuously): (T, D), added to the
    clean signal from each motion's end on (into the next motion too, when the rest is short)."""
    out = np.zeros((T, motions[0].shape[1]))
    for end, motion, rest in zip(ends, motions, rests):
        excess = motion[-1] - rest  # (D,) where the fall stopped, over the rest posture
        velocity = (motion[-1] - motion[-2]) * RATE  # deg/s, falling: sign opposite to the excess
        tau = np.clip(np.abs(excess) / np.maximum(np.abs(velocity), 1e-6), 0.05, 0.4)
        lag = np.arange(1, T - end + 1)[:, None] / RATE
        out[end:] += excess * np.exp(-lag / tau)
    return out


def _noise(rng, T, D):
    t = np.arange(T) / RATE
    freq = rng.uniform(0.2, 0.8, size=(2, D))
    phase = rng.uniform(0, 2 * np.pi, size=(2, D))
    sway = SWAY * np.sin(2 * np.pi * freq[:, None, :] * t[None, :, None] + phase[:, None, :]).sum(0)
    return sway + rng.normal(0.0, NOISE_STD, size=(T, D))


def _check_arguments(seed, joints) -> tuple[str, ...]:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"paper_like: seed must be a non-negative integer, got {seed!r}")
    if isinstance(joints, str) or not isinstance(joints, Sequence):
        raise ValueError(f"paper_like: joints must be a sequence of joint names, got {joints!r}")
    joints = tuple(joints)
    if not joints:
        raise ValueError(f"paper_like: joints must name at least one of {', '.join(PAPER_LIKE_JOINTS)}, got none")
    unknown = [j for j in joints if j not in PAPER_LIKE_JOINTS]
    if unknown:
        raise DataFormatError(f"paper_like: unknown joints {unknown}; available: {', '.join(PAPER_LIKE_JOINTS)}")
    if len(set(joints)) != len(joints):
        raise ValueError(f"paper_like: joints must not repeat, got {joints}")
    return joints


def paper_like(seed: int = 0, joints: Sequence[str] = ("arm_flex_r", "hip_flexion_r")) -> MotionDataset:
    """Synthetic squat, stoop and lifting data shaped like the study's (8 subjects, 100 Hz, OpenSim joint names).

    Contents (counts are numbers of :class:`~torchmotion.data.Segment`, i.e. demonstrations):

    - 47 raw squat trials and 47 raw stoop trials (6 per subject, 5 for S3 squat and S6 stoop). Each holds two
      demonstrations, each one down-and-up motion: rest, pick the box up, rest (0.3-3.0 s), put it down, rest.
      One trial per subject and motion starts with the box already held (put down first, then pick up).
      -> 94 ``squat`` and 94 ``stoop`` demonstrations, tagged ``pick_up`` / ``put_down``.
    - 87 lifts, already segmented (one recording = one demonstration, from box lift-off to rest on the rack):
      44 ``lift_knee`` (ground to knee height) and 43 ``lift_shoulder`` (ground to 50 cm above the shoulder).

    Generative model, per demonstration of label ``a`` (pseudo-code)::

        v = 1 + subject_z * 0.045 + trial_z * 0.043, rescaled so that Var(v) over all 188 squat/stoop demos
            = 0.0038691 (ddof=1) and mean 1 (before durations are rounded to whole samples)  # phase speed
        duration = T_nom[a] / v ; n = round(duration * 100) + 1
        s_k = tau_k + a1/pi sin(pi tau_k) + a2/(2 pi) sin(2 pi tau_k)     # true phase, tau_k = k/(n-1)
        y_k = base + gain * (peak - stand) * bump(s_k; p, hold, settle) + holding-box offset
              + settling of the previous motion + sway + noise
        bump: rise 0 -> 1 on [0, p] with velocity (u + 0.01)(1 - u)^2 (the motion is visible from the labelled
              onset on: ~13 deg/s hip at the first sample, peak velocity at 30 % of the rise), hold, then a
              raised-cosine fall cut short at ``settle`` (~5 % of the amplitude) still moving; in the rest that
              follows the joint settles exponentially with the fall's own final velocity.
        Within a subject (per trial; smaller per demonstration): offsets arm/hip 9/2.5 deg, gains 12/6 %, peak
              phase 0.035 (the arm another 0.05), timing a1/a2 0.17/0.10, the arm's own bell width 0.45.
        Between subjects: the same terms, the arm's own 1.9x larger, the hip's, the knee's and the shared
              timing 1.3x (the arm's bell width 0.25), balanced over the cohort (each term centred to std 1 and
              uncorrelated with the others that shape the same joint), so that pooled over the 8 subjects the
              spread is 1.6/1.7x one subject's (arm/hip; 1.9/1.8x averaged over seeds 0-7, 1.57-2.20 each).
        noise: white 0.07 deg plus two sway components of 1.2 deg at 0.2-0.8 Hz. Rests: 1-2 s before the first
              and after the last demonstration, 0.3-3.0 s (log-uniform) between the two.

    Calibration (``benchmarks/dataset_realism.py``; real: squats1 + squatsAsym1, repetitions by the
    visible-motion rule; paper_like seed 0: labelled squats; before: the generator up to issue 14):

    =====================================================  =================  ===============  ===============
    statistic                                              real (1 subject)   paper_like       before
    =====================================================  =================  ===============  ===============
    spread within a subject, arm / hip (deg)               18.7 / 7.9         21.2 / 7.3       7.5 / 3.6
    spread pooled over the 8 subjects, arm / hip           --                 33.2 / 12.3      9.4 / 8.0
    pooled / within, arm / hip                             --                 1.57 / 1.68      1.25 / 2.22
    arm elevation peak, mean +- std within a subject       125.6 +- 15.7      127.4 +- 18.9    137.4 +- 7.4 (all)
    white noise (robust, second differences), deg          0.06 / 0.06        0.07 / 0.07      0.50 / 0.50
    sway: std in 0.25 s of rest, arm / hip (deg)           0.85 / 0.85        0.65 / 0.59      0.48 / 0.49
    rest between repetitions (s)                           0.25-0.63          0.34-2.40        0.62-2.98
    onset abruptness (hip velocity, first 50 ms / std)     0.28               0.37             ~0.05 (zero slope)
    duration (s), CV                                       2.17, 0.062        2.22, 0.062      2.52, 0.064
    =====================================================  =================  ===============  ===============

    The hip peaks are unchanged (105 deg squat, real 104.9); stoop (no real recording here): hip 88, shoulder 88,
    knee 22 deg, peaks sooner: its hip at 20 % of the motion is within ~3 deg of the squat's (the same onset), the
    two part later (shoulder 126 vs 88 at the peak). ``STS1.mot``: seated hip flexion ~80-85, peak 100.7 deg, arm
    up to 77.6 deg -> lifts start bent at hip 95 deg, arm 55 deg (the lifts keep their raised-cosine change).

    Ground truth: ``Segment(start, end, label, tag, speed)`` with ``speed = T_nom / duration``,
    ``Recording.phase`` the true phase (NaN in rests), ``Recording.meta["box_held_at_start"]``, and
    ``MotionDataset.meta`` holding ``nominal_durations`` and ``phase_speed_variance``.

    Args:
        seed: a non-negative integer; everything is drawn from ``numpy.random.default_rng(seed)``: same seed,
            same data.
        joints: a subset of :data:`PAPER_LIKE_JOINTS`, in the order wanted.

    Returns:
        The dataset (values float32 degrees, times float64 seconds).

    Raises:
        ValueError: ``seed`` not a non-negative integer, ``joints`` not a sequence of names, empty or repeating one;
            :class:`~torchmotion.data.DataFormatError` (a ValueError) for unknown joints.

    Shape:
        each recording ``values (T, D)`` with D = ``len(joints)``.

    Example:
        >>> data = paper_like(seed=0)
        >>> data.counts()
        {'lift_knee': 44, 'lift_shoulder': 43, 'squat': 94, 'stoop': 94}
    """
    joints = _check_arguments(seed, joints)
    rng = np.random.default_rng(seed)
    subjects = _cohort(rng)
    # Draw every trial's parameters first, so that the speeds can be standardised over the whole set.
    plans = []
    low, high = np.log(MIDDLE_REST)
    for label, trials in (("squat", SQUAT_TRIALS), ("stoop", STOOP_TRIALS)):
        for i, n_trials in enumerate(trials):
            held = int(rng.integers(n_trials))
            for k in range(n_trials):
                trial = _trial_draw(rng)
                rests = (rng.uniform(*OUTER_REST), float(np.exp(rng.uniform(low, high))), rng.uniform(*OUTER_REST))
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
        pieces, segments, phase_pieces, motions, cursor = [], [], [], [], 0
        for d, (tag, hold_start, hold_end) in enumerate(order):
            demo = trial["demos"][d]
            rest = int(round(rests[d] * RATE))
            posture = _posture(subject, trial, demo, hold_start)
            pieces.append(np.repeat(posture, rest, axis=0))
            phase_pieces.append(np.full(rest, np.nan))
            cursor += rest
            if motions:
                motions[-1].append(posture[0])  # the rest the previous motion settles into
            n = int(round(NOMINAL_DURATION[label] / v[d] * RATE)) + 1
            s = _phases(n, subject, trial)
            motion = _down_up(label, s, subject, trial, demo, PAPER_LIKE_JOINTS, hold_start, hold_end)
            pieces.append(motion)
            phase_pieces.append(s)
            speed = NOMINAL_DURATION[label] / ((n - 1) / RATE)
            segments.append(Segment(cursor, cursor + n, label, tag=tag, speed=speed))
            cursor += n
            motions.append([cursor, motion])
        rest = int(round(rests[2] * RATE))
        posture = _posture(subject, trial, trial["demos"][-1], order[-1][2])
        motions[-1].append(posture[0])
        pieces.append(np.repeat(posture, rest, axis=0))
        phase_pieces.append(np.full(rest, np.nan))
        clean = np.concatenate(pieces)
        clean += _settling(len(clean), *zip(*motions))
        recordings.append(_recording(rng, [clean], phase_pieces, columns, joints, i, f"{label}_{k + 1:02d}", segments,
                                     {"box_held_at_start": held}))

    for label, counts in (("lift_knee", LIFT_KNEE), ("lift_shoulder", LIFT_SHOULDER)):
        for i, n_trials in enumerate(counts):
            for k in range(n_trials):
                trial = _trial_draw(rng)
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
