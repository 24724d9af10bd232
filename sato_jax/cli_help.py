"""The help formatter of the project's command-line tools."""

from __future__ import annotations

import argparse


class DefaultsHelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """argparse's "(default: X)" after each flag's help, but not where the default is None (the help
    then says what an unset flag means), where the help already names its default — so no help
    reads "(default: the newest) (default: None)" — nor for a switch (``store_true``: off unless
    given) or a repeatable flag's empty list."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        switch = isinstance(action, argparse._StoreTrueAction | argparse._StoreFalseAction)
        if action.default is None or action.default == [] or switch or "(default" in (action.help or ""):
            return action.help
        return super()._get_help_string(action)
