"""Every subcommand's --help reads as prose: argparse %-formats help strings but not descriptions,
so a literal ``%%`` in a description prints both signs."""

from __future__ import annotations

import argparse

import pytest

from cvsi_can.cli import build_parser


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    raise AssertionError("cvsi-can has no subcommands")


@pytest.mark.parametrize("name", sorted(_subparsers()))
def test_help_has_no_doubled_percent(name: str) -> None:
    text = _subparsers()[name].format_help()
    assert "%%" not in text, f"cvsi-can {name} --help prints '%%'"
    assert len(text.strip()) > 0
