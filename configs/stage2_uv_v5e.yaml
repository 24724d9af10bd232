# Stage II sized for a TPU v5e-16 slice (v5e:4x4): the paper's 256-example global batch as 16
# micro-batches of one window per chip, mesh data 2 x fsdp 8, initialized from stage I; the step
# of stage1_tri_v5e.yaml (remat and head groups as there: docs/tpu.md).
#   python -m sato_jax.plan --config configs/stage2_uv_v5e.yaml --topology v5e:4x4
base: stage2_uv.yaml
name: stage2_uv_v5e
model:
  remat: narrow_dots_saveable
  encoder:
    cross_head_groups: 1
train:
  batch_size: 256
  grad_accum: 16                 # 16 windows per micro-step: one per chip
  init_from: runs/stage1_tri_v5e
mesh:
  data: 2
  fsdp: 8
  tensor: 1
