"""Model FLOPs: the useful matmul work of the SATO model, counted from the config (no compile).

The MFU convention (PaLM appendix B, MaxText's ``calculate_tflops_training_per_device``): each
matmul of an [m, n] weight applied to t tokens is 2·m·n·t FLOPs forward and twice that backward,
so a training step is 3× the forward; attention adds 2·2·Dh·H FLOPs per visible (query, key)
pair forward (QKᵀ and PV) and again 3× for training. Rematerialisation's recompute is NOT
counted (it is hardware work, not model work: the compiled program's own count is the HFU's).

What is counted, per window of ``L`` tokens (padded to a multiple of ∏ shortening) and ``P``
condition points (``encoder.max_input_points`` applied):

* encoder: the Fourier-feature projection on P points; the cross block's query / output
  projections and MLP on the M latents and its key / value projection on the P points; attention
  M × P; each self-attention layer's projections and MLP on M tokens and M × M attention;
* decoder, each hourglass level at its own length ``L_d = L / (k_1···k_d)``: per block the
  self-attention projections, the cross-attention query / output projections and MLP on L_d
  tokens, its cross key / value projection on the M condition tokens, causal attention over
  L_d(L_d+1)/2 pairs (or the sliding window's band), cross-attention L_d × M; each shorten /
  upsample on the inner length; the output head on L tokens.

Not counted (not matmuls, or negligible): norms, RoPE, softmax, activations, the embedding
lookup, farthest-point sampling, the loss.
"""

from __future__ import annotations

import math

from sato_jax.model.config import ModelConfig


def causal_pairs(length: int, sliding_window: int | None = None) -> int:
    """Visible (query, key) pairs of causal attention over ``length`` tokens: Σ_p min(p+1, W)."""
    if sliding_window is None or sliding_window >= length:
        return length * (length + 1) // 2
    w = sliding_window
    return w * (w + 1) // 2 + (length - w) * w


def _mlp_weights(width: int, mlp: str, mlp_ratio: float) -> int:
    """Weights of one MLP: (2 | 1) input projections D×F plus the output F×D."""
    hidden = int(round(width * mlp_ratio))
    return (3 if mlp == "swiglu" else 2) * width * hidden


def encoder_forward_flops(cfg: ModelConfig, num_points: int) -> dict[str, float]:
    """Forward FLOPs of the point encoder for ONE example: {"matmul", "attention"}."""
    enc = cfg.encoder
    points = min(num_points, enc.max_input_points) if enc.max_input_points else num_points
    e, m = enc.width, enc.num_latents
    features = 6 * (2 * enc.num_freqs + 1)  # xyz + normal, each (x, sin, cos per frequency)
    mlp = _mlp_weights(e, enc.mlp, enc.mlp_ratio)
    matmul = 2 * points * features * e  # point_proj
    matmul += 2 * m * (2 * e * e + mlp) + 2 * points * 2 * e * e  # cross block: q, out, MLP | k, v
    matmul += enc.num_layers * 2 * m * (4 * e * e + mlp)  # self-attention layers: qkv, out, MLP
    attention = 4 * e * (m * points + enc.num_layers * m * m)
    return {"matmul": float(matmul), "attention": float(attention)}


def decoder_forward_flops(
    cfg: ModelConfig, window: int, sliding_window: int | None = None
) -> dict[str, float]:
    """Forward FLOPs of the hourglass decoder for ONE window of ``window`` tokens:
    {"matmul", "attention"}; ``sliding_window`` (tokens of each depth) bands the self-attention."""
    d, dc, m = cfg.width, cfg.encoder.width, cfg.encoder.num_latents
    multiple = math.prod(cfg.shortening)
    lengths = [-(-window // multiple) * multiple]
    for k in cfg.shortening:
        lengths.append(lengths[-1] // k)
    num_inner = len(cfg.shortening)
    per_token = 6 * d * d + _mlp_weights(d, cfg.mlp, cfg.mlp_ratio)  # qkv 3D², out, cross q, cross out
    matmul = attention = 0
    for level, blocks in enumerate(cfg.levels):
        t = lengths[min(level, 2 * num_inner - level)]
        matmul += blocks * (2 * t * per_token + 2 * m * 2 * dc * d)  # + cross k, v of the M cond tokens
        attention += blocks * 4 * d * (causal_pairs(t, sliding_window) + t * m)
    for depth, k in enumerate(cfg.shortening):
        matmul += 2 * 2 * lengths[depth + 1] * k * d * d  # shorten [k, D, D] + upsample [D, k, D]
    matmul += 2 * lengths[0] * d * cfg.vocab_size  # output head
    return {"matmul": float(matmul), "attention": float(attention)}


def forward_flops_per_example(
    cfg: ModelConfig, window: int, num_points: int, sliding_window: int | None = None
) -> float:
    """Model FLOPs of one forward pass (encoder + decoder) of one example."""
    parts = (encoder_forward_flops(cfg, num_points), decoder_forward_flops(cfg, window, sliding_window))
    return sum(part["matmul"] + part["attention"] for part in parts)


def model_flops_per_step(cfg, batch: int) -> float:
    """Model FLOPs of one training step of ``batch`` windows (global batch: divide by the device
    count for per-device figures): 3 × the forward (forward + backward), no remat recompute.

    ``cfg``: the run config (reads ``cfg.model``, ``cfg.data.window``, ``cfg.data.num_points``).
    Every window counts as full (packed rows and padding are not discounted: the step computes
    them), full causal self-attention (training uses no sliding window).
    """
    per_example = forward_flops_per_example(cfg.model, cfg.data.window, cfg.data.num_points)
    return 3.0 * batch * per_example
