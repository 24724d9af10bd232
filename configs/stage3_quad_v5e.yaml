# Stage III sized for a TPU v5e-16 slice (v5e:4x4): global batch 64 windows as 4 micro-batches of
# one window per chip, mesh data 2 x fsdp 8, fine-tuned from stage II; the step of
# stage1_tri_v5e.yaml (remat and head groups as there: docs/tpu.md).
#   python -m sato_jax.plan --config configs/stage3_quad_v5e.yaml --topology v5e:4x4
base: stage3_quad.yaml
name: stage3_quad_v5e
model:
  remat: narrow_dots_saveable
  encoder:
    cross_head_groups: 1
train:
  batch_size: 64
  grad_accum: 4
  init_from: runs/stage2_uv_v5e
mesh:
  data: 2
  fsdp: 8
  tensor: 1
