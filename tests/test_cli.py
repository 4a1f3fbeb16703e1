"""The command line: its commands, its options and its version."""

from __future__ import annotations

import pytest

from tractionlab.app.cli import build_parser, main
from tractionlab.core.version import __version__
from tractionlab.paper.studies import Backend


def test_version(capsys):
    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert capsys.readouterr().out.strip() == f"tractionlab {__version__}"


def test_every_command_is_listed_in_the_help(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    for command in ("demo", "reproduce", "simulate", "analyze", "scenario", "check", "run", "--version"):
        assert command in out


def test_the_backend_choices_are_the_enums():
    parser = build_parser()
    args = parser.parse_args(["reproduce", "--backend", "reference"])
    assert args.backend == Backend.REFERENCE
    assert parser.parse_args(["reproduce"]).backend == Backend.AUTO
    with pytest.raises(SystemExit) as info:
        parser.parse_args(["reproduce", "--backend", "gpu"])
    assert info.value.code == 2
