"""Running the command line in process, for the tests."""

import pytest

from hexcal.cli import main


def run(args, capsys):
    """Run ``hexcal ARGS`` in process; returns (exit code, stdout, stderr)."""
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return info.value.code, out.out, out.err
