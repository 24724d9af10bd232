# Stage II sized for a TPU v5e-16 slice (v5e:4x4): the paper's 256-example global batch as 4
# micro-batches of 64 windows (4 per chip), mesh data 2 x fsdp 8, initialized from stage I.
#   python -m sato_jax.plan --config configs/stage2_uv_v5e.yaml --topology v5e:4x4
base: stage2_uv.yaml
name: stage2_uv_v5e
train:
  batch_size: 256
  grad_accum: 4                  # 64 windows per micro-step: the memory of stage I's step
  init_from: runs/stage1_tri_v5e
mesh:
  data: 2
  fsdp: 8
  tensor: 1
