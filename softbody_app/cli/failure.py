"""How every subcommand reports a user mistake: one line on stderr naming the command, and exit 2."""
from __future__ import annotations

import sys


def fail(command: str, message: str, code: int = 2) -> int:
    """Print ``softbody COMMAND: MESSAGE`` to stderr and return the exit code."""
    print(f"softbody {command}: {message}", file=sys.stderr)
    return code
