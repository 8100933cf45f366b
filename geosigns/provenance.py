"""Where a model or a benchmark figure came from: the git revision of the code that made it, and records
that stay strict JSON."""

from __future__ import annotations

import math
import subprocess
from pathlib import Path
from typing import Any

_REPO = Path(__file__).resolve().parent


def git_revision(watched: tuple[str, ...] = ()) -> str:
    """HEAD's commit, with '-dirty' when any of ``watched`` (paths relative to the package folder, or
    all files when empty) has local changes; 'unknown' outside a git checkout."""
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=_REPO, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", *watched],
            cwd=_REPO,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return rev + ("-dirty" if dirty else "")


def finite(value: Any) -> Any:
    """A record with NaN / inf (no detection, a class never found) as None, so it stays strict JSON."""
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [finite(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
