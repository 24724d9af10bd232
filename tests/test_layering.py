"""The package layering: no module of sato_jax imports from a higher layer (lazy imports included)."""

from __future__ import annotations

import ast
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1] / "sato_jax"

# Lowest first; anything not listed (train, generate, evaluate, render, plan, ...) is the top level.
# No exceptions: a command-line module inside a package is checked by its package's layer.
# cli_help (the help formatter, argparse only) sits below everything: every command line uses it.
LAYERS = [
    "cli_help", "config_schema", "config_files", "mesh", "tokenizer", "data", "model", "config", "training", "sampling", "eval",
]  # fmt: skip
TOP = len(LAYERS)


def layer(module: str) -> int:
    """Layer index of a sato_jax module. A per-package `<pkg>.config` is a leaf that the composed
    `sato_jax.config` may import from any level: it sits no higher than `config`."""
    parts = module.split(".")[1:]
    if not parts or parts[0] not in LAYERS:
        return TOP
    level = LAYERS.index(parts[0])
    if parts[1:2] == ["config"]:
        level = min(level, LAYERS.index("config"))
    return level


def layer_name(module: str) -> str:
    level = layer(module)
    return "top level" if level == TOP else LAYERS[level]


def module_names(root: pathlib.Path = ROOT) -> dict[str, pathlib.Path]:
    """Every module under sato_jax/ → its file (a package is named by its __init__.py)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = ("sato_jax",) + path.relative_to(root).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(source: str, module: str, is_package: bool, known: set[str]) -> list[tuple[int, str]]:
    """(line, imported sato_jax module) for every import in `source`, in functions too; relative
    imports resolved; `from pkg import name` names the submodule pkg.name when there is one."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.append((node.lineno, sub if sub in known else base))
    return [(line, name) for line, name in found if name == "sato_jax" or name.startswith("sato_jax.")]


def upward_imports(sources: dict[str, tuple[str, str, bool]]) -> list[str]:
    """sources: module → (file label, source text, is_package). One message per upward import."""
    known = set(sources)
    errors = []
    for module, (label, text, is_package) in sorted(sources.items()):
        for line, target in imports(text, module, is_package, known):
            if layer(target) > layer(module):
                errors.append(
                    f"{label}:{line}: {module} ({layer_name(module)}) imports {target} "
                    f"({layer_name(target)}), a higher layer"
                )
    return errors


def import_cycles(sources: dict[str, tuple[str, str, bool]]) -> list[list[str]]:
    """Every set of modules that import each other in a loop (lazy imports included), each sorted:
    the strongly connected components of more than one module of the import graph (Tarjan)."""
    known = set(sources)
    graph = {
        module: sorted({t for _, t in imports(text, module, is_package, known) if t in known and t != module})
        for module, (_, text, is_package) in sources.items()
    }
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def visit(module: str) -> None:
        index[module] = low[module] = len(index)
        stack.append(module)
        for target in graph[module]:
            if target not in index:
                visit(target)
                low[module] = min(low[module], low[target])
            elif target in stack:
                low[module] = min(low[module], index[target])
        if low[module] == index[module]:  # module is the root of a component: pop it
            component = stack[stack.index(module) :]
            del stack[stack.index(module) :]
            if len(component) > 1:
                cycles.append(sorted(component))

    for module in sorted(graph):
        if module not in index:
            visit(module)
    return sorted(cycles)


def test_no_module_imports_from_a_higher_layer():
    sources = {
        name: (str(path.relative_to(ROOT.parent)), path.read_text(), path.name == "__init__.py")
        for name, path in module_names().items()
    }
    checked = {"sato_jax.mesh", "sato_jax.tokenizer.quantize", "sato_jax.data.pipeline", "sato_jax.data.preprocess",
               "sato_jax.model.summary", "sato_jax.tokenizer.cli", "sato_jax.config_files", "sato_jax.plan"}  # fmt: skip
    assert checked <= set(sources)
    assert upward_imports(sources) == []


def test_checker_catches_a_planted_upward_import():
    packages = {"sato_jax.data", "sato_jax.tokenizer"}
    planted = {
        "sato_jax.data": "",
        "sato_jax.data.pipeline": "",
        "sato_jax.tokenizer": "",
        "sato_jax.tokenizer.fake": (
            "import numpy\nfrom sato_jax.mesh import Mesh\n\n\ndef f():\n    from ..data import pipeline\n"
        ),
        "sato_jax.mesh.fake": "from sato_jax import tokenizer\nfrom sato_jax.config_files import load_sections\n",
        "sato_jax.data.fake": "import sato_jax.plan\n",
        # A CLI inside a package is no exception: reaching up for the composed config is caught.
        "sato_jax.data.preprocess": "def main():\n    from sato_jax.config import load_config\n",
        "sato_jax.config_files": "from sato_jax.config_schema import coerce\nfrom sato_jax.mesh import Mesh\n",
        "sato_jax.training.config": "from sato_jax.training import loop\n",
        "sato_jax.config": "from sato_jax.training.config import TrainConfig\n",
        "sato_jax.training.loop": "from sato_jax.data.pipeline import make_dataset\n",
        "sato_jax.plan": "from sato_jax.config import load_config\nfrom sato_jax.training import loop\n",
    }
    sources = {name: (f"{name}.py", text, name in packages) for name, text in planted.items()}
    assert upward_imports(sources) == [
        "sato_jax.config_files.py:2: sato_jax.config_files (config_files) imports sato_jax.mesh (mesh), "
        "a higher layer",
        "sato_jax.data.fake.py:1: sato_jax.data.fake (data) imports sato_jax.plan (top level), a higher layer",
        "sato_jax.data.preprocess.py:2: sato_jax.data.preprocess (data) imports sato_jax.config (config), "
        "a higher layer",
        "sato_jax.mesh.fake.py:1: sato_jax.mesh.fake (mesh) imports sato_jax.tokenizer (tokenizer), "
        "a higher layer",
        "sato_jax.tokenizer.fake.py:6: sato_jax.tokenizer.fake (tokenizer) imports sato_jax.data.pipeline "
        "(data), a higher layer",
        "sato_jax.training.config.py:1: sato_jax.training.config (config) imports sato_jax.training.loop "
        "(training), a higher layer",
    ]


def test_no_modules_import_each_other_in_a_loop():
    sources = {
        name: (str(path.relative_to(ROOT.parent)), path.read_text(), path.name == "__init__.py")
        for name, path in module_names().items()
    }
    assert import_cycles(sources) == []


def test_cycle_checker_catches_a_planted_lazy_import_loop():
    planted = {
        "sato_jax.data.a": "from sato_jax.data.b import f\n",
        "sato_jax.data.b": "def f():\n    from sato_jax.data import c\n",
        "sato_jax.data.c": "import sato_jax.data.a\n",
        "sato_jax.data.d": "from sato_jax.data.a import f\n",  # imports the loop, is not in it
    }
    sources = {name: (f"{name}.py", text, False) for name, text in planted.items()}
    assert import_cycles(sources) == [["sato_jax.data.a", "sato_jax.data.b", "sato_jax.data.c"]]
