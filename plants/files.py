"""File checks and writes shared by every loader and writer, with the one error shape.

Inputs: :func:`require_file` (an existing regular file). Outputs: :func:`output_file` and
:func:`output_dir` check a target before any work is done, and :func:`write_atomically` writes a
file under a temporary name and renames it into place, so that a reader never sees a torn file and
a failed write leaves the previous file as it was.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO, Callable


class OutputError(ValueError):
    """An output path that cannot be written (named, with what was expected)."""


def require_file(path: str | Path, what: str, kind: str) -> Path:
    """``path`` as a Path if it is an existing file, else FileNotFoundError('<what>: expected <kind>, ...')."""
    if str(path) == "":
        raise FileNotFoundError(f"{what}: expected {kind}, got an empty path")
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"{what}: expected {kind}, but {p} does not exist")
    if p.is_dir():
        raise FileNotFoundError(f"{what}: expected {kind}, got the directory {p}")
    if not p.is_file():
        raise FileNotFoundError(f"{what}: expected {kind}, got {p}, which is not a regular file (a device or a pipe)")
    if not os.access(p, os.R_OK):
        raise FileNotFoundError(f"{what}: expected {kind} that can be read, got {p} (permission denied)")
    return p


def _writable_parent(p: Path, what: str) -> None:
    """Create ``p``'s missing parents; refuse a parent that is a file or cannot be written."""
    parent = p.parent
    for ancestor in (parent, *parent.parents):
        if ancestor.exists():
            if not ancestor.is_dir():
                raise OutputError(f"{what}: expected a path in a directory, got {p} under the file {ancestor}")
            break
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise OutputError(f"{what}: expected a directory that can be created for {p}, got {err.strerror}") from None
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{what}: expected a writable directory for {p}, got {parent} (permission denied)")


def output_file(path: str | Path, what: str, *, suffix: str | None = None) -> Path:
    """``path`` checked as a file to write (its parents created): not empty, not a directory, not under a
    file, in a writable directory, and ending in ``suffix`` when given."""
    if path is None or str(path).strip() == "":
        raise OutputError(f"{what}: expected a file path{f' ending in {suffix}' if suffix else ''}, got an empty path")
    p = Path(path)
    if suffix is not None and p.suffix != suffix:
        raise OutputError(f"{what}: expected a path ending in {suffix}, got {p}")
    if p.is_dir():
        raise OutputError(f"{what}: expected a file path, got the directory {p}")
    if p.exists() and not os.access(p, os.W_OK):
        raise OutputError(f"{what}: expected a file that can be overwritten, got {p} (permission denied)")
    _writable_parent(p, what)
    return p


def output_dir(path: str | Path, what: str) -> Path:
    """``path`` checked (and created) as a directory to write into: not empty, not an existing file."""
    if path is None or str(path).strip() == "":
        raise OutputError(f"{what}: expected a directory, got an empty path")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{what}: expected a directory, got the existing file {p}")
    _writable_parent(p / "x", what)
    return p


def starts_with(path: Path, magic: bytes) -> bool:
    """Whether the file at ``path`` begins with ``magic`` (a file's kind, for :func:`write_atomically`)."""
    with open(path, "rb") as f:
        return f.read(len(magic)) == magic


#: the first bytes of the kinds of file the package writes
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def check_replaceable(path: str | Path, kind: bytes | Callable[[Path], bool] | None) -> Path:
    """``path``, if no file is there or the one there is of the kind about to replace it: ``kind`` is the magic it
    must start with, or a test of the file."""
    path = Path(path)
    same = (lambda p: starts_with(p, kind)) if isinstance(kind, bytes) else kind
    if kind is not None and (path.is_symlink() or path.exists()) and not (path.is_file() and same(path)):
        raise OutputError(f"out: expected a new file or one of the same kind to replace, got {path}, an existing "
                          "file of another kind (it is not replaced)")
    return path


def write_atomically(path: str | Path, write: Callable[[BinaryIO], None], *,
                     replaces: bytes | Callable[[Path], bool] | None = None) -> Path:
    """Call ``write(f)`` on a temporary sibling of ``path`` (opened "wb"), fsync it, then rename it onto ``path``.

    The file is written exactly at ``path`` (no suffix is added). On any error the temporary file is
    removed and ``path`` is left as it was. ``replaces``: what an existing file at ``path`` must be to be
    replaced (:func:`check_replaceable`; a recording is never overwritten by a model, say).
    """
    path = check_replaceable(path, replaces)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def write_text_atomically(path: str | Path, text: str) -> Path:
    """A text file written with :func:`write_atomically`."""
    return write_atomically(path, lambda f: f.write(text.encode()))


def read_npz_artifact(path: Path, what: str, kind: str, version: int, arrays: tuple[str, ...], *,
                      optional: tuple[str, ...] = (), accept_versions: tuple[int, ...] = ()):
    """(metadata, {name: array}) of an .npz artifact whose JSON ``metadata`` names ``kind`` and ``version``
    (or one of the older ``accept_versions``); ``optional`` arrays may be missing, other extra arrays are refused.

    Files written before artifacts carried a kind are accepted when they hold the expected arrays.
    Anything else (not an .npz, another kind, another version, missing arrays) is a ValueError naming
    what was expected and what came.
    """
    import json
    import zipfile

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as err:
        raise ValueError(f"{what}: expected an .npz file, got {path} ({err})") from None
    try:
        meta = json.loads(str(data.pop("metadata")))
    except (KeyError, ValueError):
        raise ValueError(f"{what}: expected a JSON metadata array in {path}, got none or unreadable") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{what}: expected a JSON object as metadata in {path}, got {type(meta).__name__}")
    found_kind = meta.get("kind", kind)
    if found_kind != kind:
        raise ValueError(f"{what}: expected a file of kind {kind!r}, got {found_kind!r} in {path}")
    if meta.get("format_version") != version and meta.get("format_version") not in accept_versions:
        versions = " or ".join(str(v) for v in (version, *accept_versions))
        raise ValueError(f"{what}: expected format version {versions}, got {meta.get('format_version')!r} in {path}")
    missing = [a for a in arrays if a not in data]
    if missing:
        raise ValueError(f"{what}: expected arrays {', '.join(arrays)} in {path}, missing {', '.join(missing)}")
    extra = sorted(set(data) - set(arrays) - set(optional))
    if extra and optional:
        raise ValueError(f"{what}: expected arrays among {', '.join(arrays + optional)} in {path}, "
                         f"got also {', '.join(extra)}")
    return meta, data


def is_npz_artifact(kind: str) -> Callable[[Path], bool]:
    """A test of a file: an .npz whose metadata names ``kind`` (what :func:`read_npz_artifact` reads)."""
    def test(path: Path) -> bool:
        import json
        import zipfile

        import numpy as np

        try:
            with np.load(path, allow_pickle=False) as z:
                return json.loads(str(z["metadata"])).get("kind", kind) == kind
        except (ValueError, OSError, KeyError, AttributeError, zipfile.BadZipFile, EOFError):
            return False
    return test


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
