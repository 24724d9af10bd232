# Small: the paper's hourglass shape (two shortenings by 3) at width 256, 21.7M parameters.
# A single-GPU / quick experiment size, and the sampler benchmark's "small" model.
name: small
model:
  width: 256
  heads: 4
  levels: [2, 2, 3, 2, 2]
  shortening: [3, 3]
  mlp: swiglu
  mlp_ratio: 4.0
  window: 4096
  encoder:
    width: 256
    heads: 4
    num_latents: 256
    num_layers: 4
    mlp: gelu
    query_sampling: fps
    max_input_points: 8192
data:
  window: 4096
  num_points: 8192
train:
  batch_size: 8
