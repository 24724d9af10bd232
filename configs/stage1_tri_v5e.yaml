# Stage I sized for a TPU v5e-16 slice (v5e:4x4, 16 chips of 16 GiB): the paper-sized global batch of
# 64 windows (9,216 tokens, 81,920 points each) = 4 windows per chip, mesh data 2 x fsdp 8, scanned
# layers (from sato_0p5b.yaml), attention auto (= compiled splash on TPU). Check it before reserving:
#   python -m sato_jax.plan --config configs/stage1_tri_v5e.yaml --topology v5e:4x4
base: stage1_tri.yaml
name: stage1_tri_v5e
train:
  batch_size: 64                 # global: 4 windows per chip on 16 chips
  grad_accum: 1
mesh:
  data: 2
  fsdp: 8
  tensor: 1
