"""Shared fixtures: the real test meshes of ../shared/meshes (or $SATO_SHARED_MESHES), and one JAX
compilation cache for the whole test run.

The cache: before JAX is imported, this sets ``JAX_COMPILATION_CACHE_DIR`` (a fresh temp dir, unless
the caller set one) and a zero minimum compile time, in the environment, so every xdist worker (they
inherit the controller's environment) and every CLI that a test starts as a subprocess reads and
writes the same persistent cache: each program is compiled once per run. The process that made the
directory removes it at the end.

Outside CI their tests skip, saying how to get the meshes, when the folder is absent or holds no
OBJ. With CI=true (as CI services set it) a missing folder fails the run at session start: a CI
run must not pass by skipping every real-mesh test.
"""

import os
import pathlib
import shutil
import tempfile

import pytest

from benchmarks.trainer_run import hugepage_env

if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="sato_jax_test_jit_cache.")
    os.environ["SATO_TEST_CACHE_OWNER"] = str(os.getpid())
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# XLA:CPU's LLVM backend at -O0 for the test run: most tests compile many tiny programs and run each
# briefly (measured on test_model's fwd/bwd and remat tests: 39 % less CPU time); end-to-end runs
# break even (the overfit test: 87.3 vs 87.8 CPU s). Results are compared within a run, never
# against the optimised build's bits. Inherited by the CLIs the tests start.
# Likewise XLA:CPU's legacy elemental emitters instead of its MLIR fusion emitters, which cost far
# more compile time for these small programs (test_model_attention + test_sampling_grammar +
# test_train_step + test_model's packed-segment tests, alone: 79 → 48 CPU s, same results).
FAST_COMPILE_FLAGS = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")
for flag in FAST_COMPILE_FLAGS:
    if flag.split("=")[0] not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flag).strip()


# The CPU's matmul peak (the trainer's MFU denominator) given once for the run instead of measured
# by every training process it starts (~2 s of matmuls on both cores each, ~20 processes; see
# sato_jax.training.device_peaks.CPU_PEAK_ENV). MFU figures in tests are only compared with
# themselves; tests/test_training_device_peaks.py measures the real one.
os.environ.setdefault("SATO_CPU_PEAK_FLOPS", "2e11")

# malloc on transparent huge pages for every process of the run (benchmarks/trainer_run.py: XLA:CPU
# mallocs each program's temporaries, and glibc maps the large ones afresh in 4 KiB pages). glibc
# reads the tunable at process start, so it is set here, before pytest-xdist starts its workers:
# they and every CLI a test starts inherit it. The same results; fewer page faults.
os.environ["GLIBC_TUNABLES"] = hugepage_env()["GLIBC_TUNABLES"]


def is_fast_compile_flag(flag: str) -> bool:
    """Whether an XLA_FLAGS entry is one of the test run's compile-time settings (above)."""
    return any(flag.startswith(f.split("=")[0] + "=") for f in FAST_COMPILE_FLAGS)


def env_optimised(env: dict | None = None) -> dict:
    """``env`` (default ``os.environ``) without the test run's compile-time settings (XLA's defaults),
    for a subprocess whose run time outweighs its compile time: the generalize short run trains 20
    steps and samples ~3,500 tokens (measured alone: 115.8 CPU s at -O0, 70.2 s at XLA's default
    level; 114.1 s at the default level with the legacy emitters)."""
    env = dict(os.environ if env is None else env)
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split() if not is_fast_compile_flag(f))
    return env


REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED_MESHES = pathlib.Path(os.environ.get("SATO_SHARED_MESHES", REPO_ROOT.parent / "shared" / "meshes"))
IN_CI = os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")
MISSING_MESHES = (
    f"real test meshes not found at {SHARED_MESHES} (no *.obj there): put the project's shared meshes "
    "folder at ../shared/meshes or set SATO_SHARED_MESHES=/path/to/meshes"
)


LIBTPU_MISSING = (
    "libtpu is not installed: pip install -r requirements-tpu.txt (the TPU compiler that "
    "python -m sato_jax.plan --topology runs on this CPU host)"
)


def require_libtpu() -> None:
    """Skip the calling test (or module, at import) without libtpu; under CI=true fail instead: CI
    installs requirements-tpu.txt, so a CI run must not pass by skipping the TPU-compiler tests."""
    import importlib.util

    if importlib.util.find_spec("libtpu") is not None:
        return
    if IN_CI:
        pytest.fail(f"CI=true and {LIBTPU_MISSING}")
    pytest.skip(LIBTPU_MISSING, allow_module_level=True)


GPU_AOT_MISSING = (
    "SATO_GPU_AOT_PYTHON names no Python: set it to an environment with requirements.txt and "
    "requirements-gpu-aot.txt (the CUDA PJRT plugin; .ci/run builds one)"
)


def gpu_aot_python() -> str:
    """The Python of the GPU-compile environment (``SATO_GPU_AOT_PYTHON``); without it skip the
    calling test, and under CI=true fail: CI builds that environment, so it must not pass by skipping."""
    path = os.environ.get("SATO_GPU_AOT_PYTHON", "")
    if path and os.access(path, os.X_OK):
        return path
    if IN_CI:
        pytest.fail(f"CI=true and {GPU_AOT_MISSING}")
    pytest.skip(GPU_AOT_MISSING)


def shared_mesh_paths() -> list[pathlib.Path]:
    """All OBJ files of ../shared/meshes, sorted; empty when the folder is absent."""
    if not SHARED_MESHES.is_dir():
        return []
    return sorted(SHARED_MESHES.glob("*.obj"))


def shared_mesh_params() -> list:
    """`shared_mesh_paths()` for a parametrize; when there are none, one skipped case that says why
    (pytest's own "empty parameter set" skip does not say how to get the meshes)."""
    return shared_mesh_paths() or [pytest.param(None, marks=pytest.mark.skip(reason=MISSING_MESHES))]


def pytest_configure(config):
    import sys

    if "jax" in sys.modules:  # imported before this file (a plugin): its config read the env too early
        import jax

        jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)


def pytest_collection_modifyitems(session, config, items):
    """Slow (end-to-end) tests first, then the tests of modules that share an expensive module
    fixture, then the rest; each group keeps its own order.

    The suite runs with ``--dist loadgroup``: a module marked ``xdist_group`` goes whole to one
    xdist worker (its module fixture, e.g. an 8-device subprocess or a trained run, is built once);
    every other test is handed out on its own, in this order, so the long ones start first and none
    of them runs alone at the end.
    """

    def rank(item) -> int:
        if item.get_closest_marker("slow"):
            return 0
        return 1 if item.get_closest_marker("xdist_group") else 2

    items.sort(key=rank)


def pytest_unconfigure(config):
    if os.environ.get("SATO_TEST_CACHE_OWNER") == str(os.getpid()):
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


def pytest_sessionstart(session):
    if IN_CI and not shared_mesh_paths():
        raise pytest.UsageError(f"CI=true and {MISSING_MESHES}")


def write_two_island_obj(path, k=0.0):
    """Two unit quads side by side (one pentagon-free strip), each its own UV island; UVs sheared by k."""
    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)]
    uv = [(x + k * y, y) for x, y, _ in v[:4]] + [(x + k * y + 5, y) for x, y, _ in (v[1], v[4], v[5], v[2])]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"vt {a} {b}" for a, b in uv]
    lines += ["f 1/1 2/2 3/3 4/4", "f 2/5 5/6 6/7 3/8"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="session")
def tiny_model():
    """(model config, random params) of the one tiny model (tests/tiny_model.py)."""
    from tiny_model import TINY_MODEL, random_params

    from sato_jax.config import load_config

    cfg = load_config(None, TINY_MODEL).model
    return cfg, random_params(cfg)


@pytest.fixture
def shared_meshes_dir() -> pathlib.Path:
    if not shared_mesh_paths():
        if IN_CI:
            pytest.fail(f"CI=true and {MISSING_MESHES}")
        pytest.skip(MISSING_MESHES)
    return SHARED_MESHES


def pytest_terminal_summary(terminalreporter, exitstatus):
    """pytest exits 5 when it collected nothing: say so, so that CI fails with a reason."""
    if exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED:
        terminalreporter.write_line(
            "error: pytest collected no tests (exit 5): check the tests/ path", red=True
        )
