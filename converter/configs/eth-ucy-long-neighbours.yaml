# Social-Transmotion, trajectory only, ETH-UCY, the long schedule with twice the weight on the
# other agents' loss (issue 16, R22): eth-ucy-long.yaml with train.neighbour_loss_weight 2.
# weights/README.md says on which folds it beat the long recipe and ships.
model:
  preset: traj
  t_obs: 8
  t_pred: 12
  d_model: 64
  num_heads: 4
  dim_feedforward: 256
  num_layers_local: 2
  num_layers_global: 2
  person_rows: 1000
  dropout: 0.0
  modality_mask_rate: 0.3      # no effect: the traj preset has no other cue
  meta_mask_rate: 0.0
train:
  epochs: 120
  batch_size: 32
  lr: 1.0e-3
  lr_schedule: cosine
  lr_min_factor: 0.01
  lr_decay_at: 0.8          # unused with the cosine schedule
  lr_decay: 0.1
  warmup_steps: 200
  grad_clip: 1.0
  rotate: true
  flip: true
  scale_range: [0.75, 1.33]
  shuffle_neighbours: true
  max_samples_per_epoch: 0
  window_stride: 1
  one_primary_per_window: true
  neighbour_loss_weight: 2.0     # the other agents' loss at twice the primary's weight (R22)
  max_val_samples: 300
  val_batch_size: 16
  seed: 0
  time_budget_minutes: 0
  ckpt_every_minutes: 10
  threads: 1
  bf16: false                # bfloat16 autocast measured 2.4x slower than float32 on this CPU for this model
  max_agents: 8
  freeze_person_rows: true
  device: auto
data:
  root: /work/shared/data/eth-ucy
  fold: null
