# Paper scale (SATO Sec. 5): 0.5B hourglass decoder + ~0.27B point-cloud encoder.
# Model section only; training stages inherit from this file with `base: sato_0p5b.yaml`.
name: sato_0p5b
model:
  width: 1024
  heads: 8
  levels: [4, 4, 5, 4, 4]  # 21 blocks: 4@1 -> 4@3 -> 5@9 -> 4@3 -> 4@1 (DeepMesh / Meshtron shape)
  shortening: [3, 3]
  mlp: swiglu
  mlp_ratio: 4.0  # SwiGLU hidden 4096 (two input projections): 21.0M params per block (20·D²)
  window: 9216
  compute_dtype: bfloat16
  param_dtype: float32
  remat: full
  scan_layers: true  # each level's blocks and the encoder's self-attention layers: one nn.scan each (docs/model.md)
  encoder:
    # Hunyuan3D ShapeVAE-style, trained from scratch: width 1024, 16 heads, GELU MLP x4.
    # 1 cross-attention block (FPS queries -> all points) + 20 self-attention blocks
    # (ShapeVAE's 8 encoder layers + its latent transformer cut from 16 to 12 layers,
    # paper Sec. 5; the KL bottleneck is dropped since the condition is trained end to end).
    width: 1024
    heads: 16
    num_latents: 1024
    num_layers: 20
    num_freqs: 8
    mlp: gelu
    mlp_ratio: 4.0
    query_sampling: fps
    max_input_points: 0  # use all 81,920 points as keys/values
    # The cross-attention's K/V (and the 81,920 projected, normalised points) for 4 of the 16 heads
    # at a time, one rematerialised scan step each: stage 1 on v5e-16 9.45 -> 6.35 GiB per chip.
    cross_head_groups: 4
data:
  window: 9216
  num_points: 81920
