"""File checks shared by every loader, with the one error shape."""

from __future__ import annotations

import os
from pathlib import Path


def require_file(path: str | Path, what: str, kind: str) -> Path:
    """``path`` as a Path if it exists, else FileNotFoundError('<what>: expected <kind>, but <path> does not exist')."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what}: expected {kind}, but {p} does not exist")
    return p


def cache_dir() -> Path:
    """The package's cache folder: ``$TDCR_CACHE_DIR``, else ``~/.cache/tdcr-loop`` (created)."""
    root = os.environ.get("TDCR_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "tdcr-loop")
    path = Path(root)
    path.mkdir(parents=True, exist_ok=True)
    return path


def cached_file(kind: str, *key: object, suffix: str = ".npz") -> Path:
    """The cache file for ``kind`` made from ``key`` (anything with a stable repr): cache_dir()/kind_<hash><suffix>."""
    import hashlib

    digest = hashlib.sha256(repr(key).encode()).hexdigest()[:16]
    return cache_dir() / f"{kind}_{digest}{suffix}"


def save_atomically(path: Path, save) -> None:
    """Call ``save(tmp)`` for a temporary sibling of ``path``, then move it into place (no torn cache files)."""
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp{path.suffix}")
    save(tmp)
    os.replace(tmp, path)
