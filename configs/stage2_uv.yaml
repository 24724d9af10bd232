# Stage II (paper Sec. 5): UV post-training (C1uv island markers), initialized from stage I.
# Paper: 256 A800 GPUs, ~80K steps (~3 days), cosine lr 1e-4 -> 1e-5. On a 64-chip job,
# grad_accum 4 keeps the paper's 256-example global batch (set grad_accum: 1 on 256 chips).
base: stage1_tri.yaml
name: stage2_uv
data:
  path: data/shards/uv           # meshes with 10-300 UV islands (data.filters.min_islands / max_islands)
  mode: tri
  uv: true
train:
  steps: 80000
  batch_size: 256
  grad_accum: 4
  warmup_steps: 1000
  init_from: runs/stage1_tri     # params only: a workdir, its checkpoints/ or one step directory
