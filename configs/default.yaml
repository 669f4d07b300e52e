# The shipped default model: trained on the default data recipe (configs/data_default.yaml)
# on 2 CPU cores. Table 6's optimiser (AdamW, betas 0.9/0.95, eps 1e-8, wd 1e-10, cosine,
# linear warm-up, clip 1.0) with a CPU-sized model, a higher learning rate for the short run,
# fp32 (bf16 autocast is slower than fp32 on most CPUs) and no gradient checkpointing.
model:
  hidden_size: 256
  num_layers: 4
  num_heads: 4
  num_kv_heads: 4
  intermediate_size: 768
  num_points: 1024
  num_visual_tokens: 64
optim:
  lr: 1.0e-3
  warmup_steps: 150
  scheduler: cosine
train:
  steps: 1600
  batch_size: 16
  mixed_precision: "no"
  gradient_checkpointing: false
  save_every: 250
  keep_checkpoints: 2
  log_every: 10
  num_threads: 2
