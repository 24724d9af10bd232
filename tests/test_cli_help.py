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
    text = " ".join(parser.format_help().split())
    assert "(default: None)" not in text
    assert "draws per cloud (default: 4)" in text
    assert "(default: the newest) --out" in text and "(default: WORKDIR/out) --draws" in text
    assert "(default 0: the benchmark's)" in text and "(default: 0)" not in text
    assert "input lines (default" not in text  # a required flag has no default to show
