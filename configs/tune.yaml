# End-to-end tuning of the noise parameters on one fold of the embedded paper-like dataset.
# Run:   python train/tune.py fit --config configs/tune.yaml [--data.fold 3] [--trainer.max_epochs 20]
# Score: python train/tune.py test --config configs/tune.yaml --ckpt_path runs/tune/fold0/version_0/checkpoints/last.ckpt
# Export: torchmotion export --checkpoint .../last.ckpt --out checkpoints/tuned_fold0.pt
# Settings printed with their defaults by: python train/tune.py fit --print_config
seed_everything: 0
trainer:
  accelerator: cpu
  strategy: auto            # e.g. ddp_spawn (gloo on CPU processes) with devices: 2
  devices: 1
  num_nodes: 1
  max_epochs: 12
  log_every_n_steps: 1
  enable_progress_bar: true  # on stderr
  num_sanity_val_steps: 0
  logger:
    class_path: lightning.pytorch.loggers.TensorBoardLogger
    init_args: {save_dir: runs/tune, name: fold0}
  callbacks:
    # the best epoch by val/loss (epoch=E-step=S.ckpt) ...
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {monitor: val/loss, mode: min, save_top_k: 1}
    # ... and last.ckpt, the last epoch, overwritten every epoch: a monitored callback's save_last writes only
    # when its monitor improves (Lightning 2.6), so its last.ckpt would be the best epoch again
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args: {filename: last, save_top_k: 1, enable_version_counter: false}
model:
  database: null            # null: the fold's database, learned by the data module on the training subjects
  online: {}                # OnlineConfig fields: the pipeline and the parameters' initial values (the defaults)
  # the parameters the default pipeline reads (phase belief, labelled onset): rho_cond^2, P0, Sigma_y scale and
  # the belief's temperature (process_noise, noise_scale: the IEKF, phase: iekf_paper; gamma: onset soft_dtw)
  tune: [conditioning_noise, initial_variance, observation_noise_scale, belief_obs_weight]
  cross_entropy_weight: 1.0
  lr: 0.08
  start: onset              # or stream: from the lead-in (set data.lead_in, e.g. 60; online: {onset: soft_dtw})
  max_future: 50            # future samples in each pair's joint predictive density
  eps: 0.05                 # bounded cross-entropy: at most -log(eps) = 3 nats per pair
  figures: true
data:
  dataset: paper_like
  options: {seed: 0}
  labels: [squat, stoop]
  fold: 0                   # held-out subject = the fold-th sorted subject; models never see it, nor does tuning
  n_tune: 1                 # tuning subjects (after the held-out one, cyclically); the rest train the models
  model: ppca
  model_options: {n_latent: 5}
  align: linear            # the phase the online filter reads: linear in time (issue 16)
  n_samples: 100
  batch_size: 8
  progress_low: 0.15
  progress_high: 0.85
  levels: [0.2, 0.5, 0.8]
  lead_in: 0                # samples before each onset served with the pairs (model.start: stream only)
