"""Every command line the README and docs/ show parses with its tool's parser today, and its
``--config`` / ``--set`` load against the config schema: a renamed flag or key fails here, naming
the page and line, instead of in a user's shell.

Read: fenced code blocks and inline code spans of README.md and docs/*.md. Not read: usage
synopses (``[--flag …]`` brackets, ``usage:`` lines), a tool named without arguments, commands with placeholders (``…``, ``$VAR``,
``KEY=VALUE``, ``CONFIG``, ``STAGE``) and text after a shell operator or ``#``. Nothing runs: each
tool's ``main`` is stopped at its first ``parse_args``, which hands over the parser.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import pathlib
import re
import shlex

import pytest

from sato_jax.config import load_config
from sato_jax.config_schema import ConfigError

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMAND = re.compile(r"python3? -m ((?:sato_jax|benchmarks)(?:\.\w+)+)(?=[\s`]|$)((?:[ \t]+[^\s`|;&>#]+)*)")
OPTIONAL = re.compile(r"\[(?:-|[A-Z])[^\[\]]*\]")  # a synopsis' [--flag VALUE] group: checked without it
PLACEHOLDER = re.compile(r"…|\.\.\.|\$|KEY=VALUE|\bCONFIG\b|\bSTAGE\b|<|\[-")
# The tool behind `python -m X` where X's main lives elsewhere.
MAIN_OF = {
    "sato_jax.tokenizer": "sato_jax.tokenizer.cli",
    "sato_jax.demo": "sato_jax.demo.__main__",
    "benchmarks.generalize": "benchmarks.generalize.cli",
}
# Documented on purpose as a mistake (the error message it gives is what the page shows).
DELIBERATE_ERRORS = {"train.stepz=3"}


def code_texts(text: str) -> list[tuple[int, str, bool]]:
    """(line number, code, fenced) of each fenced block line and each inline code span (spans may
    cross a line break in prose; a backslash-continued block line is joined with the next)."""
    out, fenced, lines = [], False, text.splitlines()
    prose: list[tuple[int, str]] = []
    i = 0
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif fenced:
            start = i
            while line.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                line = line.rstrip()[:-1] + " " + lines[i].strip()
            out.append((start + 1, line, True))
        else:
            prose.append((i + 1, line))
        i += 1
    joined = "\n".join(line for _, line in prose)
    starts = [n for n, _ in prose]
    for match in re.finditer(r"`([^`]+)`", joined):
        out.append((starts[joined.count("\n", 0, match.start())], match.group(1).replace("\n", " "), False))
    return out


def documented_commands() -> list[tuple[str, str, list[str], bool]]:
    """(page:line, module, argv, whole) of every checkable command line; ``whole``: from a code
    block (an inline span may name a tool with one flag, ``generate --input``, as prose)."""
    found = []
    for page in PAGES:
        for line_no, code, fenced in code_texts(page.read_text()):
            if code.lstrip().startswith("usage:"):
                continue
            for match in COMMAND.finditer(code):  # a synopsis' [--flag …] groups dropped first
                rest = OPTIONAL.sub(" ", match.group(2))
                if not rest.strip() or PLACEHOLDER.search(rest):  # a tool named, or a placeholder
                    continue
                try:
                    argv = shlex.split(rest)
                except ValueError:  # a quote the span cut (inline code quoting a shell line)
                    continue
                found.append((f"{page.name}:{line_no}", match.group(1), argv, fenced))
    return found


class _Parser(Exception):
    def __init__(self, parser):
        self.parser = parser


def parser_of(module: str, monkeypatch) -> argparse.ArgumentParser:
    """The parser ``module``'s ``main`` builds, taken at its first ``parse_args`` (nothing runs)."""

    def hand_over(parser, args=None, namespace=None):
        raise _Parser(parser)

    with monkeypatch.context() as patch:
        patch.setattr(argparse.ArgumentParser, "parse_args", hand_over)
        try:
            importlib.import_module(MAIN_OF.get(module, module)).main([])
        except _Parser as got:
            return got.parser
    raise AssertionError(f"{module}: main() parsed no arguments")


COMMANDS = documented_commands()


def test_the_pages_show_commands_for_every_tool_the_readme_lists():
    modules = {module for _, module, _, _ in COMMANDS}
    assert len(COMMANDS) > 100, len(COMMANDS)  # the extraction reads the pages at all
    for tool in ("sato_jax.train", "sato_jax.generate", "sato_jax.evaluate", "sato_jax.render", "sato_jax.plan",
                 "sato_jax.tokenizer", "sato_jax.data.preprocess", "sato_jax.model.summary", "sato_jax.demo",
                 "benchmarks.generalize"):  # fmt: skip
        assert tool in modules, tool


def test_every_documented_command_line_parses_and_its_config_overrides_load(monkeypatch):
    parsers: dict[str, argparse.ArgumentParser] = {}
    problems = []
    for where, module, argv, whole in COMMANDS:
        if module not in parsers:
            parsers[module] = parser_of(module, monkeypatch)
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            try:
                args = parsers[module].parse_args(argv)
            except SystemExit as stop:
                said = (err.getvalue().strip().splitlines() or [""])[-1]  # exit 0: --help, a listing
                fragment = not whole and re.search("arguments are required|expected one argument", said)
                if stop.code and not fragment:
                    problems.append(f"{where}: python -m {module} {shlex.join(argv)}: {said}")
                elif fragment:  # prose naming a flag or two: argparse stops at what is missing first
                    known = parsers[module]._option_string_actions
                    unknown = [a for a in argv if a.startswith("-") and a.split("=")[0] not in known]
                    if unknown:
                        problems.append(f"{where}: python -m {module} {shlex.join(argv)}: unknown {unknown}")
                continue
        overrides = [o for o in getattr(args, "overrides", None) or [] if o not in DELIBERATE_ERRORS]
        config = getattr(args, "config", None)
        if config is None and not overrides:
            continue
        if config is not None and not config.endswith((".yaml", ".yml")):
            config = f"configs/{config}.yaml"  # the benchmarks take a config's name
        try:
            with monkeypatch.context() as patch:
                patch.chdir(ROOT)
                load_config(config, overrides)
        except (ConfigError, FileNotFoundError, ValueError) as err_:
            problems.append(f"{where}: python -m {module} {shlex.join(argv)}: {err_}")
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize(
    "text, want",
    [
        ("```\npython -m sato_jax.train --config configs/tiny.yaml \\\n    --set train.steps=2\n```", 1),
        ("run `python -m sato_jax.plan --config\nconfigs/tiny.yaml --json` here", 1),
        ("usage `python -m sato_jax.render MESH [--uv]`", 0),  # a synopsis
        ("`python -m sato_jax.train --config configs/X.yaml --set …`", 0),  # a placeholder
    ],
)
def test_the_reader_joins_continued_lines_and_spans_and_skips_synopses(text, want):
    codes = code_texts(text)
    got = [m for _, code, _ in codes for m in COMMAND.finditer(code) if not PLACEHOLDER.search(m.group(2))]
    assert len(got) == want, codes
