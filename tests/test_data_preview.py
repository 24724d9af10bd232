"""The procedural families' preview picture: its documented command, and matplotlib only on demand."""

import pathlib
import subprocess
import sys

from PIL import Image

ROOT = pathlib.Path(__file__).resolve().parents[1]  # python -m finds sato_jax from the repo root


def test_python_m_preview_command_writes_a_png(tmp_path):
    out = tmp_path / "families.png"
    cmd = [sys.executable, "-m", "sato_jax.data.preview", str(out), "--seed", "1"]
    result = subprocess.run(cmd, capture_output=True, text=True, check=True, cwd=ROOT, timeout=300)
    assert result.stdout.strip() == str(out)
    with Image.open(out) as img:
        assert img.size[0] > 500 and img.size[1] > 400


def test_dataset_modules_do_not_import_matplotlib():
    modules = ["primitives", "procedural", "parametric", "preview", "sources"]
    code = (
        "import sys\n"
        + "".join(f"import sato_jax.data.{m}\n" for m in modules)
        + "print(sorted(m for m in sys.modules if m.split('.')[0] in ('matplotlib', 'mpl_toolkits', 'PIL')))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT, timeout=300
    )
    assert result.stdout.strip() == "[]"
