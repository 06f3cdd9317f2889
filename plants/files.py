"""File checks shared by every loader, with the one error shape."""

from __future__ import annotations

from pathlib import Path


def require_file(path: str | Path, what: str, kind: str) -> Path:
    """``path`` as a Path if it exists, else FileNotFoundError('<what>: expected <kind>, but <path> does not exist')."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what}: expected {kind}, but {p} does not exist")
    return p
