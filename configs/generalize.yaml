# Generalisation proof (issue #18): parametric families (box, prism, pyramid, tube, stairs, torus)
# with continuous sizes and integer segment counts; 48 held-out meshes whose continuous parameters lie
# in held-out strata (never seen, inside the training ranges; docs/generalization.md) and 48
# validation meshes (the outer quarters of those strata): the trainer's eval split and every choice.
#   python -m benchmarks.generalize                 # train (budgeted) → generate held-out → score vs retrieval
#   python -m sato_jax.train --config configs/generalize.yaml --workdir runs/generalize
name: generalize
model:
  width: 128
  heads: 4
  levels: [1, 3, 1]        # one more inner block (a third of the length): validation single draw 0.641 vs
                           # 0.584 with [1, 2, 1] (run 8, docs/generalization.md), 1.78 s vs 1.75 s per step
  shortening: [3]
  mlp: swiglu
  window: 512              # >= the longest sequence (412 tokens) + 1: whole meshes, EOS included
  encoder:
    width: 128
    heads: 4
    num_latents: 64
    num_layers: 1
    query_sampling: fps
data:
  source: parametric
  mode: quad
  window: 512
  num_points: 2048
  seed: 0
  worker_count: 0
  pack: true               # several meshes per 512-token row (88 % real targets instead of 37 %)
  pack_slots: 3            # clouds encoded per row: a 4th slot raised the fill 1 % and the step 23 %
  parametric:
    num_train: 8192        # 1,365 meshes per family (x 4 quarter turns in the pipeline)
    num_heldout: 48        # 8 per family: scored once per finished recipe
    num_validation: 48     # 8 per family: the eval loss and every choice (sampling, checkpoint, K)
    seed: 0
    strata: 8
  filters:
    min_faces: 1
    max_faces: 200        # triangles counted (a torus of 60 quads = 120)
train:
  steps: 1800             # 54 min on an idle 2-core CPU (run 6: 1.75 s per packed step of 16 x 512 tokens, ~38
                          # meshes, with malloc on huge pages as benchmarks.generalize runs the trainer; without
                          # them ~2.06 s: export GLIBC_TUNABLES=glibc.malloc.hugetlb=1 when training by hand)
  batch_size: 16
  lr: 2.0e-3
  min_lr: 1.0e-4
  warmup_steps: 50
  weight_decay: 0.0
  log_every: 20
  eval_every: 100          # validation loss curve (all 48 validation meshes)
  eval_batches: 3
checkpoint:
  every: 300
  keep: 4                  # steps 900..1800 kept: the benchmark compares all 4 on validation
