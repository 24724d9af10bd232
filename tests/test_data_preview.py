"""The procedural families' preview picture: its documented command, and matplotlib only on demand."""

import runpy
import subprocess
import sys

from PIL import Image


def test_python_m_procedural_preview_command_writes_a_png(tmp_path, monkeypatch):
    out = tmp_path / "families.png"
    # The documented command `python -m sato_jax.data.procedural --preview ...`, run in-process.
    monkeypatch.setattr(sys, "argv", ["procedural", "--preview", str(out), "--seed", "1"])
    runpy.run_module("sato_jax.data.procedural", run_name="__main__")
    with Image.open(out) as img:
        assert img.size[0] > 500 and img.size[1] > 400


def test_dataset_modules_do_not_import_matplotlib():
    modules = ["primitives", "procedural", "parametric", "preview", "sources"]
    code = (
        "import sys\n"
        + "".join(f"import sato_jax.data.{m}\n" for m in modules)
        + "print(sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'mpl_toolkits', 'PIL')))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"
