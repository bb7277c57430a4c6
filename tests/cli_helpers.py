"""Running ``softbody`` in-process from the CLI tests."""
from __future__ import annotations

from softbody_app.cli.main import main


def cli(argv, capsys):
    """Run ``softbody`` in-process: (exit code, stdout, stderr)."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse errors exit from inside main
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err
