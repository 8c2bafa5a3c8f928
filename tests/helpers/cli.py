"""Running ``sampo`` commands in tests."""

from __future__ import annotations

from sampo.cli import main


def one_line_error(capsys, *args) -> str:
    """The command ``args`` fails with exit status 2 and a one-line message: that message."""
    capsys.readouterr()
    assert main(list(args)) == 2
    msg = capsys.readouterr().err.strip()
    assert "\n" not in msg
    return msg
