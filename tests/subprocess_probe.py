"""Scripts run in a fresh interpreter: what a process-wide setting does is only seen in a
process that had not made it yet."""

from __future__ import annotations

import subprocess
import sys


def fresh_python(script: str, *args: str) -> str:
    """The standard output of ``python -c script *args`` in a new process (which must succeed)."""
    done = subprocess.run(
        [sys.executable, "-c", script, *args], capture_output=True, text=True, check=True
    )
    return done.stdout.strip()
