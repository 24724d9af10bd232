"""The tools' help formatter: each flag's default shown once, never "(default: None)"."""

from __future__ import annotations

import argparse

from sato_jax.cli_help import DefaultsHelpFormatter


def test_help_shows_a_real_default_once_and_never_none_or_a_second_default():
    parser = argparse.ArgumentParser(prog="tool", formatter_class=DefaultsHelpFormatter)
    parser.add_argument("--lines", required=True, help="input lines")
    parser.add_argument("--step", type=int, help="checkpoint step (default: the newest)")
    parser.add_argument("--out", help="output folder (default: WORKDIR/out)")
    parser.add_argument("--draws", type=int, default=4, help="draws per cloud")
    parser.add_argument("--seed", type=int, default=0, help="seed (default 0: the benchmark's)")
    parser.add_argument("--json", action="store_true", help="one JSON line")
    parser.add_argument("--set", action="append", default=[], help="an override; repeatable")
    text = " ".join(parser.format_help().split())
    assert "one JSON line --set" in text and "repeatable (default" not in text  # switches, empty lists
    assert "(default: None)" not in text
    assert "draws per cloud (default: 4)" in text
    assert "(default: the newest) --out" in text and "(default: WORKDIR/out) --draws" in text
    assert "(default 0: the benchmark's)" in text and "(default: 0)" not in text
    assert "input lines (default" not in text  # a required flag has no default to show


COMMAND_LINES = [
    "sato_jax.train", "sato_jax.generate", "sato_jax.evaluate", "sato_jax.render", "sato_jax.plan",
    "sato_jax.tokenizer.cli", "sato_jax.data.preprocess", "sato_jax.data.preview", "sato_jax.model.summary",
    "sato_jax.demo.__main__", "benchmarks.accelerator", "benchmarks.attention", "benchmarks.data",
    "benchmarks.demo", "benchmarks.eval", "benchmarks.logging_overhead", "benchmarks.model",
    "benchmarks.overfit", "benchmarks.packing", "benchmarks.sampler", "benchmarks.schedule",
    "benchmarks.tokenizer", "benchmarks.tpu_compile_profile", "benchmarks.train", "benchmarks.uv_backends",
    "benchmarks.uv_export", "benchmarks.generalize.cli", "benchmarks.generalize.redraw",
    "benchmarks.generalize.sweep",
]  # fmt: skip


def test_every_flag_of_every_command_line_has_help(monkeypatch, capsys):
    """Each tool's --help explains every flag: the parser each ``main`` builds is read as it parses
    ``--help`` (nothing runs), and a flag without help text fails, named."""
    import importlib

    seen = {}
    parse = argparse.ArgumentParser.parse_args

    def reading(parser, args=None, namespace=None):
        seen.setdefault(current, []).append(parser)
        return parse(parser, args, namespace)

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", reading)
    bare = []
    for current in COMMAND_LINES:
        try:
            importlib.import_module(current).main(["--help"])
        except SystemExit:
            pass
        assert current in seen, f"{current}: main() built no parser"
        for parser in seen[current]:
            for action in parser._actions:
                if not isinstance(action, argparse._HelpAction) and not (action.help or "").strip():
                    bare.append(f"{current} {'/'.join(action.option_strings) or action.dest}")
    capsys.readouterr()
    assert not bare, bare
