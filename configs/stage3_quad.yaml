# Stage III (paper Sec. 5): quad-mesh fine-tuning (stride-2 strips, UV kept), from stage II.
# Paper: 64 A800 GPUs, ~25K steps (~1 day), constant lr 1e-5.
base: stage1_tri.yaml
name: stage3_quad
data:
  path: data/shards/quad         # the 120K UV-annotated quad meshes
  mode: quad
  uv: true
train:
  steps: 25000
  batch_size: 64
  lr: 1.0e-5
  schedule: constant
  warmup_steps: 0
  init_from: runs/stage2_uv      # or runs/stage1_tri (paper: "from I/II")
