# Stage I (paper Sec. 5): triangle-mesh pre-training of the 0.5B model.
# Paper: 64 A800 GPUs, ~200K steps (~7 days), cosine lr 1e-4 -> 1e-5, random 9K-token windows,
# 81,920 condition points. Sized here for a TPU v5p-64 slice or 64 GPUs (8 nodes x 8).
#   launch/tpu_pod.sh configs/stage1_tri.yaml      launch/slurm.sbatch configs/stage1_tri.yaml
base: sato_0p5b.yaml
name: stage1_tri
data:
  source: arrayrecord
  path: data/shards/tri          # written by python -m sato_jax.data.preprocess (a shared filesystem or gs://)
  mode: tri
  uv: false
  window: 9216
  num_points: 81920
  worker_count: 8                # Grain worker processes per host
train:
  steps: 200000
  batch_size: 64                 # global: one 9,216-token window per chip
  lr: 1.0e-4
  min_lr: 1.0e-5
  schedule: cosine
  warmup_steps: 2000
  weight_decay: 0.1
  clip_norm: 1.0
  grad_accum: 1
  log_every: 50
  eval_every: 2000
  eval_batches: 8
checkpoint:
  every: 1000
  keep: 3
  async_save: true
mesh:                            # 64 chips: 8-way FSDP inside a host/node, data parallel across
  data: -1
  fsdp: 8
  tensor: 1
