model:
  hidden_size: 256
  num_layers: 4
  num_heads: 4
  num_kv_heads: 4
  intermediate_size: 768
  max_position_embeddings: 512
  text_vocab_size: 2048
  pretrained_lm: null
  num_points: 1024
  num_visual_tokens: 64
  group_size: 32
  point_dims:
  - 64
  - 128
  point_hidden: 256
  coord_scale: 10.0
  attn_implementation: sdpa
  action_layout: solved29
  point_normals: false
  retrieval: false
  numeric_bins: false
  contact_pointer: true
  pointer_sigma: 0.003
  pointer_relative: true
  contact_patches: 16
  actions_first: false
data:
  split: train
  with_contacts: true
  shuffle_contacts: 1.0
  position_dropout: 0.0
  rotation_augment: none
  grasp_type_prompt: 0.0
optim:
  lr: 0.0003
  betas:
  - 0.9
  - 0.95
  eps: 1.0e-08
  weight_decay: 1.0e-10
  warmup_steps: 20
  scheduler: cosine
  grad_clip: 1.0
train:
  steps: 300
  batch_size: 16
  grad_accum: 1
  mixed_precision: 'no'
  gradient_checkpointing: false
  seed: 0
  log_every: 10
  save_every: 100
  keep_checkpoints: 2
  num_threads: 2
  bin_label_sigma: 1.0
  init_from: runs/self/ftP4
  preference_weight: 1.0
  preference_beta: 0.1
  preference_batch: 8
