"""Where a command writes its own output files (`--out` of export, render and report).

Checked before any work, so that a path that cannot hold the output costs one line and
exit 2 instead of a traceback after the agent is loaded or the figures are drawn.
"""

from __future__ import annotations

from pathlib import Path


def out_problem(out: str | Path, *, directory: bool) -> str | None:
    """Why `out` cannot be written (one line, naming the path), or None if it can.

    `directory`: `out` is a directory to fill (export, report); else a file (render). The
    nearest existing ancestor must be a directory: a path at or below a file is refused."""
    path = Path(out).expanduser().absolute()
    if directory and path.exists() and not path.is_dir():
        return f"--out: {out} is a file, not a directory"
    if not directory and path.is_dir():
        return f"--out: {out} is a directory, not a file"
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                return f"--out: {parent} is a file, not a directory"
            return None
    return None
