"""Shared fixtures: the real test meshes of ../shared/meshes (skipped when absent)."""

import os
import pathlib

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]
SHARED_MESHES = pathlib.Path(os.environ.get("SATO_SHARED_MESHES", REPO_ROOT.parent / "shared" / "meshes"))


def shared_mesh_paths() -> list[pathlib.Path]:
    """All OBJ files of ../shared/meshes, sorted; empty when the folder is absent."""
    if not SHARED_MESHES.is_dir():
        return []
    return sorted(SHARED_MESHES.glob("*.obj"))


def write_two_island_obj(path, k=0.0):
    """Two unit quads side by side (one pentagon-free strip), each its own UV island; UVs sheared by k."""
    v = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)]
    uv = [(x + k * y, y) for x, y, _ in v[:4]] + [(x + k * y + 5, y) for x, y, _ in (v[1], v[4], v[5], v[2])]
    lines = [f"v {x} {y} {z}" for x, y, z in v] + [f"vt {a} {b}" for a, b in uv]
    lines += ["f 1/1 2/2 3/3 4/4", "f 2/5 5/6 6/7 3/8"]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def shared_meshes_dir() -> pathlib.Path:
    if not SHARED_MESHES.is_dir():
        pytest.skip(f"real test meshes not found at {SHARED_MESHES} (set SATO_SHARED_MESHES)")
    return SHARED_MESHES


def pytest_terminal_summary(terminalreporter, exitstatus):
    """pytest exits 5 when it collected nothing: say so, so that CI fails with a reason."""
    if exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED:
        terminalreporter.write_line(
            "error: pytest collected no tests (exit 5): check the tests/ path", red=True
        )
