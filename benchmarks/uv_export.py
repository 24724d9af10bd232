"""What writing real UVs adds to `generate`: write_mesh with UVs vs without, against generate's time.

    python -m benchmarks.uv_export [--repeats 5] [--config tiny] [--sampler-tokens 1024]

One JSON object per line on stdout:

* ``write`` (per mesh and format): a shared mesh encoded and decoded as `generate` decodes
  (``decode(...).to_mesh(repair=True)``, timed too: one warm-up, then ``--repeats`` runs), then
  ``write_mesh`` timed with UVs (per-island LSCM + packing + vt / TEXCOORD_0) and with
  ``uvs=False`` (island ids only, what generate wrote before): one warm-up, then ``--repeats``
  (>= 3) alternating runs; median, min and max seconds.
* ``sampler``: tokens/s of the jitted, cached sampler (``--config``, random parameters: speed does
  not depend on their values) at batch 1 over ``--sampler-tokens`` tokens, warm-up + >= 3 runs.
* ``generate_share`` (per write record): the estimated wall time of `generate` for that mesh,
  ``tokens / tokens_per_s + decode_s + write_s(no UVs)`` (the mesh's own token count; the
  condition sampling and checkpoint load, which only add to it, are left out), and
  ``uv_overhead = (write_s(UVs) - write_s(no UVs)) / that``. With the tiny model the sampler is as
  cheap as it gets, so this is the largest share UV export can take; a trained 0.5B model is
  ~30x slower per token.

Uses ../shared/meshes (SATO_SHARED_MESHES); the 5K-face target meshes are spot_triangulated (5,856
triangles) and spot_quadrangulated (2,928 quads = 5,856 triangles).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import statistics
import tempfile

import numpy as np

from benchmarks import timing
from benchmarks.jsonl import emit
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.mesh import load_mesh, write_mesh
from sato_jax.tokenizer import decode, encode

SHARED = pathlib.Path(
    os.environ.get("SATO_SHARED_MESHES", pathlib.Path(__file__).resolve().parents[2] / "shared" / "meshes")
)
MESHES = (
    ("spot_triangulated.obj", "tri"),
    ("spot_quadrangulated.obj", "quad"),
    ("makehuman_hair_bob01.obj", "quad"),
    ("kenney_lanternDouble.obj", "tri"),
)


def stats(times: list[float]) -> dict:
    median, low, high = timing.stats(times)
    return {"median_s": median, "min_s": low, "max_s": high, "runs": len(times)}


def sampler_tokens_per_s(config: str, tokens: int, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    import sato_jax.model as model_lib
    from sato_jax.config import load_config
    from sato_jax.sampling.sampler import Sampler

    cfg = load_config(f"configs/{config}.yaml").model
    rng = np.random.default_rng(0)
    shapes = model_lib.param_shapes(cfg)
    params = jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape) * 0.05, s.dtype), shapes)
    num_points = max(cfg.encoder.num_latents, cfg.encoder.max_input_points, 1)
    xyz = rng.uniform(-0.5, 0.5, (1, num_points, 3))
    points = np.concatenate([xyz, xyz / np.linalg.norm(xyz, axis=-1, keepdims=True)], -1).astype(np.float32)
    sampler = Sampler(cfg)

    def run():
        return sampler.generate(params, points, max_tokens=tokens, stop_when_done=False, chunk_tokens=256)

    runs = timing.time_runs(run, repeats)  # the warm-up compiles
    times, out = runs.wall, runs.result
    rates = [int(out.generated_tokens) / t for t in times]
    return {
        "config": config,
        "tokens": int(out.generated_tokens),
        **stats(times),
        "tokens_per_s": statistics.median(rates),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.uv_export",
        description=__doc__.split("\n")[0],
    )
    p.add_argument("--repeats", type=int, default=5, help="timed runs per measurement (>= 3)")
    p.add_argument("--config", default="tiny", help="model config of the sampler timing (configs/NAME.yaml)")
    p.add_argument("--sampler-tokens", type=int, default=1024, help="tokens per sampler run")
    p.add_argument("--no-sampler", action="store_true", help="skip the sampler timing (write records only)")
    args = p.parse_args(argv)
    timing.require_repeats(p, args.repeats)
    sampler = None
    if not args.no_sampler:
        sampler = sampler_tokens_per_s(args.config, args.sampler_tokens, args.repeats)
        emit(name="sampler", **sampler)
    tmp = pathlib.Path(tempfile.mkdtemp(prefix="uv_export_"))
    for name, mode in MESHES:
        path = SHARED / name
        if not path.is_file():
            emit(name="write", mesh=name, skipped=f"not found: {path}")
            continue
        source = load_mesh(path)
        tokens = encode(source.vertices, source.faces, mode=mode, face_island=source.face_island)
        decoded = timing.time_runs(
            lambda tokens=tokens, mode=mode: decode(tokens, mode=mode).to_mesh(repair=True), args.repeats
        )
        decode_times, mesh = decoded.wall, decoded.result
        for suffix in (".obj", ".glb"):
            out = tmp / f"{path.stem}{suffix}"
            writes = timing.time_interleaved(  # one warm-up each, then alternating: drift hits both alike
                {
                    "uv": lambda out=out, mesh=mesh: write_mesh(out, mesh),
                    "no_uv": lambda out=out, mesh=mesh: write_mesh(out, mesh, uvs=False),
                },
                args.repeats,
            )
            with_uv, without = writes["uv"], writes["no_uv"]
            record = {
                "mesh": name,
                "mode": mode,
                "format": suffix[1:],
                "faces": mesh.num_faces,
                "triangles": int(len(mesh.triangles())),
                "islands": int(len(np.unique(mesh.face_island))),
                "tokens": int(len(tokens)),
                "write_uv": stats(with_uv),
                "write_no_uv": stats(without),
                "decode": stats(decode_times),
            }
            if sampler is not None:
                generate_s = (
                    len(tokens) / sampler["tokens_per_s"]
                    + statistics.median(decode_times)
                    + statistics.median(without)
                )
                extra = statistics.median(with_uv) - statistics.median(without)
                record["generate_share"] = {
                    "config": sampler["config"],
                    "generate_s_estimate": generate_s,
                    "uv_extra_s": extra,
                    "uv_overhead": extra / generate_s,
                }
            emit(name="write", **record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
