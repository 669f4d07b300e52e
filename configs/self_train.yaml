# One round of self-training of the shipped default model (configs/default.yaml's model and
# data sections, which a fine-tune must keep): the model starts from train.init_from (given
# on the command line: the model that `dexter prep self` sampled) and trains on the dataset
# that command wrote, the data engine's grasps plus the model's own that held. A short run at
# a lower learning rate than the first, so the weights move onto the new rows without losing
# what the first run learned (docs/model.md, "Self-training on judged own grasps").
model:
  hidden_size: 256
  num_layers: 4
  num_heads: 4
  num_kv_heads: 4
  intermediate_size: 768
  num_points: 1024
  num_visual_tokens: 64
  action_layout: solved29
  contact_pointer: true
  pointer_relative: true
  contact_patches: 16
data:
  position_dropout: 0.0
optim:
  lr: 3.0e-4
  warmup_steps: 20
  scheduler: cosine
train:
  steps: 300
  bin_label_sigma: 1.0
  batch_size: 16
  mixed_precision: "no"
  gradient_checkpointing: false
  save_every: 100
  keep_checkpoints: 2
  log_every: 10
  num_threads: 2
