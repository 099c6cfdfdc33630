# Real OpenSim joint angles (one subject, 100 Hz): squat against sit-to-stand.
# Data: ../shared/data/opencap-expert1 (see its README), or $TORCHMOTION_DATA/opencap-expert1, or dataset.root.
# With one subject, cross-validation leaves one *trial* out: models are learned from the repetitions of all
# other trials; the held-out raw trial (5 repetitions with short pauses) is the live stream.
# The trials carry no repetition labels: repetitions are segmented by DTW (section III-A-1) against one
# manually segmented reference repetition per motion, given below in seconds of a named trial.
name: opencap
dataset:
  name: opencap_expert1
  folder: opencap-expert1   # looked up under $TORCHMOTION_DATA, then ../shared/data
  root: null
  options: {}
joints: [arm_flex_r, hip_flexion_r, knee_angle_r]   # shoulder elevation and hip flexion as in the study, plus
                                                    # the knee, which separates squat from sit-to-stand
labels: [squat, sit_to_stand]
lift_labels: []              # no lifting in this set: IV-E is skipped
cv: trial
segmentation:
  method: dtw
  trials:                    # which trial files hold which motion (the file name is the only label)
    squat: [squats1, squatsAsym1]
    sit_to_stand: [STS1, STSAsym1, STSFast1, STSweakLegs1]
  references:                # one manually segmented repetition per motion: trial, start and end (s)
    squat: {trial: squats1, start: 0.25, end: 2.35}
    sit_to_stand: {trial: STS1, start: 0.55, end: 3.00}
models:
  ppca: {n_latent: 3}        # 3, not the study's 5: a held-out squat trial leaves only 5 squat repetitions
                            # (PPCA needs n_latent + 2 demonstrations)
  promp: {n_basis: 20}
align: {method: linear, n_samples: 100}    # the phase the online filter reads (issue 16)
online: {}
evaluation:
  onset_tolerance: 30
  lifting: false
quick:
  evaluation: {folds: 2, mhe: false}
tiny:
  evaluation: {folds: 1, max_recordings: 1, figures: false, iekf_runs: false}
