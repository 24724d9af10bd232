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
  source: procedural
  mode: tri
  window: 512
  num_points: 2048
  procedural:
    num_meshes: 64
  filters:
    min_faces: 100
    max_faces: 3000
train:
  steps: 200
  batch_size: 4
  log_every: 10
checkpoint:
  every: 100
  keep: 2
