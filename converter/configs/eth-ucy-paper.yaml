# Social-Transmotion, trajectory only, ETH-UCY (8 observed + 12 predicted frames at 2.5 fps).
# The paper's model size (docs/model.md §2.3): d_model 128, 4 heads, feed-forward 1024, 6 CMT + 3 ST layers.
model:
  preset: traj
  t_obs: 8
  t_pred: 12
  d_model: 128
  num_heads: 4
  dim_feedforward: 1024
  num_layers_local: 6
  num_layers_global: 3
  person_rows: 1000
  dropout: 0.1
  modality_mask_rate: 0.3
  meta_mask_rate: 0.1
train:
  epochs: 50
  batch_size: 32
  lr: 1.0e-4
  lr_decay_at: 0.8       # x lr_decay after this fraction of the epochs
  lr_decay: 0.1
  warmup_steps: 0         # >0: linear learning-rate warm-up over this many steps
  grad_clip: 1.0
  rotate: true           # random rotation about the vertical axis
  shuffle_neighbours: true
  max_samples_per_epoch: 0   # 0: all
  window_stride: 1           # >1 keeps every k-th (overlapping) window of the training files
  max_val_samples: 2000      # evenly spaced subset of val/ (0: all)
  val_batch_size: 64
  seed: 0
  time_budget_minutes: 0     # 0: no limit
  ckpt_every_minutes: 10
  threads: 1
  bf16: false
  max_agents: 0              # >0: train on the primary and its max_agents-1 nearest neighbours (cost ~ agents^2)
  freeze_person_rows: false  # keep person-table rows 1.. at their random init (see train.py)
  device: auto
data:
  root: /work/shared/data/eth-ucy
  fold: null                 # eth | hotel | univ | zara1 | zara2 (sets train/val/test)
