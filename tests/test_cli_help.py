"""Every ``seerl`` command answers ``--help`` with its usage and options."""

from __future__ import annotations

import pytest

from seerl.cli import COMMANDS, main


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_every_command_has_help(command, capsys):
    with pytest.raises(SystemExit) as exit_:
        main([command, "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: seerl {command}") and "options:" in out
