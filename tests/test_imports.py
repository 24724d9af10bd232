"""Every module of sato_jax/ and benchmarks/ imports in a clean interpreter.

A package that the code imports at module level but that no requirements file installs fails here,
in one test naming the module and the missing package, instead of deep inside some other test (or
only on a fresh machine). Optional extras (bpy, gradio, ...) must be imported lazily, inside the
function that needs them.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]

IMPORT_ALL = """
import importlib, json, sys, traceback
failed = {}
for name in sys.argv[1:]:
    try:
        importlib.import_module(name)
    except BaseException as err:  # SystemExit from an import is a failure too
        failed[name] = f"{type(err).__name__}: {err}"
print(json.dumps(failed))
"""


def module_names(package: str) -> list[str]:
    """Dotted names of every module under REPO_ROOT/package (``__main__`` modules excluded: they run)."""
    root = REPO_ROOT / package
    names = []
    for path in sorted(root.rglob("*.py")):
        parts = (package,) + path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__main__":
            continue
        names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    return names


def test_every_module_of_the_package_and_the_benchmarks_imports():
    names = module_names("sato_jax") + module_names("benchmarks")
    assert {"sato_jax.mesh.uv", "sato_jax.train", "benchmarks.generalize"} <= set(names)
    run = subprocess.run(
        [sys.executable, "-c", IMPORT_ALL, *names],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert run.returncode == 0, run.stderr[-3000:]
    failed = json.loads(run.stdout.strip().splitlines()[-1])
    assert failed == {}, "modules that do not import:\n" + "\n".join(f"  {k}: {v}" for k, v in failed.items())


def test_trimesh_optional_imports_that_the_code_reaches_are_installed():
    """trimesh imports some packages only inside the functions that need them (networkx in
    ``repair.fix_winding``, which ``write_mesh`` with UVs calls; rtree in ``proximity``): the import
    test above cannot see those, so name them here."""
    import importlib

    for name in ("networkx", "rtree", "scipy.spatial"):
        importlib.import_module(name)


def test_importing_the_package_keeps_libtpu_quiet_on_a_machine_without_a_tpu():
    """With requirements-tpu.txt installed, JAX would start libtpu on every machine and libtpu
    writes warnings to stderr when it finds no chip; ``import sato_jax`` picks CPU there instead
    (this machine has neither TPU nor GPU), so a CPU command prints exactly what it did before."""
    from conftest import require_libtpu

    require_libtpu()
    env = {k: v for k, v in os.environ.items() if k != "JAX_PLATFORMS"}
    code = "import jax, sato_jax; print(jax.devices()[0].platform)"  # jax first: the harder order
    run = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True,
                         timeout=120, env=env)  # fmt: skip
    assert run.returncode == 0 and run.stdout.strip() == "cpu", run.stderr[-3000:]
    assert run.stderr == ""
