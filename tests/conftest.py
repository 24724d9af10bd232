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
