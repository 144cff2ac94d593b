# Social-Transmotion, trajectory only, ETH-UCY: the recipe the shipped weights/eth-ucy-*.safetensors use.
# Same small model as eth-ucy.yaml (d_model 64, 2 + 2 layers); what differs is how it is trained, chosen
# for a 2-core CPU (weights/README.md has the measurements behind each choice):
#   * one random primary per window each epoch, and the loss also covers every other agent of the scene
#     whose future is known (the window's other primaries), in the primary's frame, weight 1: one
#     forward supervises ~7 agents instead of 1, and an epoch is ~12x shorter;
#   * no meta-masking and no dropout (zara1, val ADE on 300 samples: 0.452 after 8 minutes without
#     them, 0.486 after 24 minutes with them);
#   * lr 1e-3 after a 200-step linear warm-up, x0.1 for the last 20% of the epochs.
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
  epochs: 50
  batch_size: 32
  lr: 1.0e-3
  lr_decay_at: 0.8
  lr_decay: 0.1
  warmup_steps: 200
  grad_clip: 1.0
  rotate: true
  shuffle_neighbours: true
  max_samples_per_epoch: 0
  window_stride: 1
  one_primary_per_window: true
  neighbour_loss_weight: 1.0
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
