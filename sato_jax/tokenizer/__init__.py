"""SATO strip tokenizer (SPEC §2): NumPy only.

encode(vertices, faces, mode=, face_island=) → int32 tokens; encode_with_report → (tokens, report);
decode(tokens, mode=, weld=) → DecodedMesh (never raises for its tokens); sequence_stats / mesh_stats;
roundtrip_exact; orient_faces; quantization helpers in `sato_jax.tokenizer.quantize`.
"""

from sato_jax.tokenizer.cleanup import CleanMesh, CleanupReport, prepare_mesh
from sato_jax.tokenizer.decode import DecodedMesh, decode
from sato_jax.tokenizer.encode import EncodeReport, encode, encode_with_report
from sato_jax.tokenizer.orient import orient_faces
from sato_jax.tokenizer.quantize import dequantize, quantize
from sato_jax.tokenizer.stats import canonical_faces, mesh_stats, roundtrip_exact, sequence_stats

__all__ = [
    "CleanMesh",
    "CleanupReport",
    "DecodedMesh",
    "EncodeReport",
    "canonical_faces",
    "decode",
    "dequantize",
    "encode",
    "encode_with_report",
    "mesh_stats",
    "orient_faces",
    "prepare_mesh",
    "quantize",
    "roundtrip_exact",
    "sequence_stats",
]
