# Tiny config: built-in procedural data, runs on a laptop CPU in a few minutes.
# The README's main job: python -m sato_jax.train --config configs/tiny.yaml
name: tiny
model:
  width: 64
  heads: 4
  levels: [1, 1, 1]
  shortening: [3]
  mlp: swiglu
  window: 512
  encoder:
    width: 64
    heads: 4
    num_latents: 32
    num_layers: 1
data:
  source: procedural       # built-in meshes, no download (12 families, quad meshes with UV islands)
  mode: tri
  window: 512
  num_points: 2048
  seed: 0
  worker_count: 0          # in-process loading + one prefetch thread
  eval_fraction: 0.125     # 8 of the 64 meshes held out
  procedural:
    num_meshes: 64
  filters:
    min_faces: 100         # procedural meshes have 100-3000 faces (paper: 500-16000)
    max_faces: 3000
train:
  steps: 200
  batch_size: 4            # global, split over all devices and processes
  lr: 1.0e-3               # a tiny model learns faster at a higher rate (paper scale: 1e-4)
  min_lr: 1.0e-4
  warmup_steps: 10
  log_every: 10
  eval_every: 50           # eval loss on the held-out meshes
  eval_batches: 2
checkpoint:
  every: 100
  keep: 2
mesh:
  data: -1                 # all devices data parallel
  fsdp: 1
  tensor: 1
