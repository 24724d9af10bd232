# Overfit proof (issue #7, paper Sec. 5.5.1): 4 small procedural quad meshes x 4 z-rotations.
# The model must read the point cloud to know which of the 16 (mesh, rotation) sequences to emit.
#   python -m sato_jax.train --config configs/overfit.yaml --workdir runs/overfit
#   python -m benchmarks.overfit --workdir runs/overfit --skip-train
name: overfit
model:
  # The proof's figures (docs/overfit.md) were measured with dense attention; pinned so that it
  # reruns bit for bit (blockwise, auto's CPU choice, equals it up to float rounding).
  attention_impl: dense
  width: 128
  heads: 4
  levels: [1, 2, 1]
  shortening: [3]
  mlp: swiglu
  window: 1024             # >= the longest sequence (1,017 tokens) + 1: whole meshes, EOS included
  encoder:
    width: 128
    heads: 4
    num_latents: 64
    num_layers: 1
    query_sampling: fps
data:
  source: procedural
  mode: quad               # quad strips; the same sequences decode as triangles too (SPEC 2.3)
  window: 1024
  num_points: 2048
  seed: 0
  worker_count: 0
  eval_fraction: 0.0       # train on all 4 meshes
  procedural:
    num_meshes: 4          # mesh i = families[i] seeded (52, i): 112-170 polygons (all quads), 224-340 triangles
    seed: 52
    families: [extrusion, rounded_box, quad_sphere, stairs]
  filters:
    min_faces: 100
    max_faces: 400
train:
  steps: 600              # 12 min 50 s on an idle 2-core CPU (1.27 s/step); 200 steps leave the rotation ambiguous
  batch_size: 4
  lr: 2.0e-3
  min_lr: 2.0e-4
  warmup_steps: 20
  weight_decay: 0.0
  log_every: 20
checkpoint:
  every: 200
  keep: 1
