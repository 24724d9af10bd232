"""Evaluation (paper Sec. 5.1/5.2, SPEC §7): geometry metrics, UV unwrap + distortion, pictures.

- `metrics`: NC / CD / HD / F1@0.003 from seeded surface samples after SPEC §2.1 normalization.
- `distortion`: per-triangle Jacobian singular values → L2 stretch, area and angle distortion,
  symmetric Dirichlet; per-island normalization; area-weighted medians; `artist_uv_distortion`
  scores an OBJ's own (artist) UVs the same way (read by `sato_jax.mesh.obj.read_obj_uv`).
- `unwrap` (+ `lscm`): one chart per predicted island (LSCM, xatlas or Blender), OBJ with `vt`.
- `pairing`, `report`: what `python -m sato_jax.evaluate` is built from.
- `pictures`: matplotlib renders (imported on demand; not re-exported here to keep imports light).
"""

from sato_jax.eval.distortion import UVDistortion, uv_distortion
from sato_jax.eval.metrics import GeometryMetrics, mesh_metrics, point_cloud_metrics
from sato_jax.eval.unwrap import UVUnwrap, unwrap, unwrap_distortion, write_uv_obj

__all__ = [
    "GeometryMetrics",
    "UVDistortion",
    "UVUnwrap",
    "mesh_metrics",
    "point_cloud_metrics",
    "unwrap",
    "unwrap_distortion",
    "uv_distortion",
    "write_uv_obj",
]
