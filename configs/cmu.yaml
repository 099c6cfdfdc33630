# CMU motion-capture exercise routines (subjects 13 and 14, resampled to 100 Hz by the adapter).
# Data: ../shared/data/cmu-mocap6 (or $TORCHMOTION_DATA/cmu-mocap6, or dataset.root); where absent, the
# compact subset shipped inside torchmotion is used (dataset.root null and no folder found).
# Motions: the exercises present for both subjects. Leave one subject out: models learned from the other
# subject's repetitions; the held-out subject's whole routines are the live streams (the exercises run straight
# into each other, with no rests: a hard case for onset detection). The labels mark 0.1 s blocks holding
# several repetitions: repetitions are segmented by DTW against one reference repetition per exercise and subject,
# the start of that subject's first block of it (its length from the block's first autocorrelation peak).
name: cmu
dataset:
  name: cmu_mocap6
  folder: cmu-mocap6
  root: null
  options: {}
joints: null                 # every channel the adapter keeps (femur, tibia, humerus, lower back)
labels: [auto]               # "auto" = every exercise present for both subjects
lift_labels: []
cv: subject
segmentation:
  method: dtw
  reference: autocorrelation # one repetition per exercise, cut from its first training block
  min_period_s: 0.6
  max_period_s: 3.0
  options: {max_cost_ratio: 1.0}   # torchmotion.align.segment filters; the 11-channel routines need a looser
                                   # cost bound than its default 0.25 to find most repetitions
models:
  ppca: {n_latent: 1}        # one training subject gives only 3-6 repetitions per exercise (PPCA needs
                             # n_latent + 2); "auto" labels keep the exercises with enough in every fold
  promp: {n_basis: 20}
align: {method: linear, n_samples: 100}    # the phase the online filter reads (issue 16)
online: {q_deg: 15.0, q_spread: null}   # onset tolerance per joint: the study's 8 deg finds no onset in these continuous
                             # 11-channel routines, 25 deg adds false positives (measured on one routine)
evaluation:
  onset_tolerance: 30
  lifting: false
quick:                       # the 11-channel phase runs dominate the cost: IV-B is left to the full run
  evaluation: {folds: 1, max_recordings: 1, mhe: false, iekf_runs: false}
tiny:
  evaluation: {folds: 1, max_recordings: 1, figures: false, iekf_runs: false}
