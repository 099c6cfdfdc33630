# The study's experiments (section IV of the paper) on the embedded paper-like dataset, with the study's own
# settings: LTW + NLAAF alignment, the IEKF on the speed with the clock started at the detected onset, the onset
# tolerance q = 8 degrees per joint. (configs/paper.yaml: the same experiments with the library's defaults.)
# Run:  torchmotion evaluate --config configs/paper_study.yaml [--quick] [--out reports/paper_study]
# Every key not given here takes its default from torchmotion/evaluation/config.py (DEFAULTS).
name: paper_study
seed: 0
dataset:
  name: paper_like          # torchmotion.datasets.load name; embedded, needs no files
  root: null                # a folder (relative to this file) for datasets that read files
  options: {seed: 0}        # passed to the dataset loader
joints: null                # null = every joint of the dataset (shoulder elevation, hip flexion)
labels: [squat, stoop]      # the motions of IV-A..IV-D (prior 1/2 each)
lift_labels: [lift_knee, lift_shoulder]   # IV-E: pooled into one "lift" model beside squat and stoop
cv: subject                 # inter-subject cross-validation: every subject held out once
models:                     # the two databases compared side by side
  ppca: {n_latent: 5}       # 5 latent variables (following Aertbelien & De Schutter)
  promp: {n_basis: 20}      # 20 basis functions per joint
align:
  method: ltw_nlaaf         # local time warping + NLAAF averaging (section III-A-1)
  n_samples: 100            # phase grid of the learned models
online:                     # torchmotion.online.OnlineConfig fields: the study's settings
  {phase: iekf_paper, q_spread: null, q_deg: 8.0, onset_posture: absolute}   # (X = 30, every 10 samples, v0 = 1, P0 = 0.0038691, rho_cond^2 = 0.001)
evaluation:
  levels: [0.2, 0.5, 0.8]   # progress at which intent and prediction are scored (IV-C, IV-D)
  onset_tolerance: 30       # a detection up to 30 samples (0.3 s) before a labelled onset, or inside the
                            # labelled segment, is a P+ (manual labels are "subject to interpretation")
  failure_phase: 0.7        # an IEKF run fails when its phase at the motion's end is below this
  end_slack: 50             # samples after a labelled end within which a level may still be registered
  folds: null               # null = all subjects; an int = the first n held-out subjects
  max_recordings: null      # per held-out subject; null = all
  max_train_demos: null     # per label and fold; null = all
  iekf_runs: true           # IV-B: IEKF from the labelled onset on every demonstration
  mhe: true                 # IV-B: MHE (10 obs) and full-horizon MHE curves as the benchmark
  lifting: true             # IV-E
  baselines: [nn_dtw, hold_last, model_mean, oracle]
  figures: true
  dtw_downsample: 2         # nearest-neighbour DTW baseline works on every 2nd sample (speed)
quick:                      # --quick: under two minutes on a 2-core machine
  evaluation: {folds: 2, max_recordings: 4, mhe: false}
tiny:                       # the test suite's smoke run (applied after quick)
  evaluation: {folds: 1, max_recordings: 1, max_train_demos: 8, figures: false, lifting: false,
               iekf_runs: false, baselines: [hold_last, model_mean, oracle, nn_dtw]}
