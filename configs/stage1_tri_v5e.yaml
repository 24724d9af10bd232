# Stage I sized for a TPU v5e-16 slice (v5e:4x4, 16 chips of 16 GiB): the paper-sized global batch of
# 64 windows (9,216 tokens, 81,920 points each) as 4 micro-batches of one window per chip, mesh
# data 2 x fsdp 8, scanned layers (from sato_0p5b.yaml), attention auto (= compiled splash on TPU).
# One window per chip per micro-batch leaves room to keep every projection but the MLP's hidden pair
# for the backward pass (remat narrow_dots_saveable: no recompute of the other matmuls) and the
# points' K/V for all heads at once (cross_head_groups 1): 6.3 GiB per chip, and the TPU compiler
# lowers smaller fusions (compile 169 -> 121 s at the median on a 2-core host; the same step read
# 137-155 s in a slower phase of that VM, 119-137 s, median 124, in another), for a memory-bound
# roofline (MFU ceiling 71 % instead of 100 %: docs/tpu.md; the old step: --set train.grad_accum=1
# --set model.remat=full --set model.encoder.cross_head_groups=4). Check it before reserving:
#   python -m sato_jax.plan --config configs/stage1_tri_v5e.yaml --topology v5e:4x4
base: stage1_tri.yaml
name: stage1_tri_v5e
model:
  remat: narrow_dots_saveable
  encoder:
    cross_head_groups: 1
train:
  batch_size: 64                 # global: 4 micro-batches of 16 windows (one per chip)
  grad_accum: 4
mesh:
  data: 2
  fsdp: 8
  tensor: 1
