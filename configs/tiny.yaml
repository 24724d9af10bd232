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
  batch_size: 4
  log_every: 10
checkpoint:
  every: 100
  keep: 2
