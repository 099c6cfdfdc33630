# The study's experiments (section IV of the paper) on the embedded paper-like dataset, with the library's defaults
# (linear alignment, the phase belief, thresholds in units of the data's spread). The study's own settings:
# configs/paper_study.yaml.
# Run:  torchmotion evaluate --config configs/paper.yaml [--quick] [--out reports/paper]
# Every key not given here takes its default from torchmotion/evaluation/config.py (DEFAULTS).
name: paper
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
  method: linear            # linear time normalisation: the phase the online filter reads, s = v (t - t0) / T_nom
                            # (issue 16); configs/paper_study.yaml keeps the study's LTW + NLAAF
  n_samples: 100            # phase grid of the learned models
online:                     # torchmotion.online.OnlineConfig fields; empty = the library's defaults
  {}                        # (X = 30, every 10 samples, q = 1.1 spreads per joint, v0 = 1, P0 = 0.0038691, ...)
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
calibrate:                  # the forecast's bands (torchmotion.evaluation.calibration; the library's default is off)
                            # (8 folds: 95 % coverage 69/72/75 -> 91.5/93.5/92.2 % PPCA, 64/73/78 -> 87.1/89.1/92.7 %
                            # ProMP at 20/50/80 %; intent and MAE unchanged; 8-10 s per fold and model type)
  enabled: true             # per fold: learn on the training subjects minus the next subject, play that subject's
                            # streams through the predictor, fit the band parameter (std x a(p) (1 + b(p) tau), p the
                            # progress at the forecast, tau s ahead) there, apply it to the fold's held-out subject
  levels: null              # the knots p of the fit (progress at which the inner forecasts are taken); null = the
                            # evaluation's levels
  nominal: [0.5, 0.8, 0.95] # the band levels whose coverage the fit matches ...
  weights: [1.0, 1.0, 4.0]  # ... with these weights on the squared coverage errors (95 %'s target is half as wide)
  growth: false             # also fit b (growth per second ahead); held out it did not beat a scale per knot
quick:                      # --quick: 46 s wall, 46 s CPU on a 2-core machine (full run: 9 min, 9 min CPU)
  evaluation: {folds: 2, max_recordings: 4, mhe: false}
tiny:                       # the test suite's smoke run (applied after quick)
  evaluation: {folds: 1, max_recordings: 1, max_train_demos: 8, figures: false, lifting: false,
               iekf_runs: false, baselines: [hold_last, model_mean, oracle, nn_dtw]}
