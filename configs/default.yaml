# The shipped default model: trained on the default data recipe (configs/data_default.yaml)
# on 2 CPU cores. Table 6's optimiser (AdamW, betas 0.9/0.95, eps 1e-8, wd 1e-10, cosine,
# linear warm-up, clip 1.0) with a CPU-sized model, a higher learning rate for the short run,
# fp32 (bf16 autocast is slower than fp32 on most CPUs) and no gradient checkpointing.
# What the model is asked to learn (docs/model.md): the solved layout (joints, then corrections
# to the palm pose its contacts and joints solve to), ordinal HL-Gauss targets, every contact
# position kept (the solves need the points), the relative contact pointer (contact
# positions copied from the cloud's points, scored by their distances to the contacts written
# before), and contact patches (each contact also names which of 16 regions of its link
# touches, so decoding fits the palm pose point to point instead of sliding the points over
# the links).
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
  lr: 1.0e-3
  warmup_steps: 100
  scheduler: cosine
train:
  steps: 900
  bin_label_sigma: 1.0
  batch_size: 16
  mixed_precision: "no"
  gradient_checkpointing: false
  save_every: 250
  keep_checkpoints: 2
  log_every: 10
  # one thread: the w/o-ER twin trains on the other core, and a second OpenMP thread on a busy
  # machine mostly waits
  num_threads: 1
