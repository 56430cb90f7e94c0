"""Output folders: which OUT may be replaced, the swap that replaces it, and safe robot folder names.

msotool only ever deletes what it wrote itself. Every output folder holds a marker file (``MARKER``);
``--force`` replaces a folder only if it has one, and never one that is the working directory, an input,
or holds an input. A new output is built in a ``.<name>.partial`` sibling and swapped in whole: the old
folder is removed only after the new one is complete, and a failure leaves no ``.partial`` behind.
"""

from __future__ import annotations

import hashlib
import os
import re
import shutil
import unicodedata
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from .. import __version__
from ..errors import OutputError, UsageError

MARKER = ".msotool-output"
NAME_MAX = 64  # a robot folder's name, in characters (file systems allow 255 bytes)
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]")


def is_ours(path: Path) -> bool:
    """True if ``path`` is a folder msotool wrote (it holds the marker file)."""
    return path.is_dir() and not path.is_symlink() and (path / MARKER).is_file()


def _contains(parent: Path, child: Path) -> bool:
    return child == parent or parent in child.parents


def check_out(out: str | Path, inputs: Iterable[str | Path] = (), force: bool = False) -> Path:
    """Refuse an OUT that must not be written or replaced; returns it as a Path (UsageError otherwise)."""
    if str(out).strip() == "":
        raise UsageError("the output folder is an empty string")
    path = Path(out)
    where = str(out)
    real = path.resolve()
    if _contains(real, Path.cwd().resolve()):
        raise UsageError("the output folder is the working directory or holds it; choose a new folder", where)
    for raw in inputs:
        inp = Path(raw).resolve()
        if _contains(real, inp):
            raise UsageError(f"the output folder holds the input {raw}; choose another folder", where)
    if path.is_symlink() or (path.exists() and not path.is_dir()):
        raise UsageError("the output path exists and is not a folder", where)
    if path.exists():
        _check_replaceable(path, force, where)
    parent = real.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError("cannot write the output folder here (read-only or not a folder)", str(parent))
    return path


def _check_replaceable(path: Path, force: bool, where: str) -> None:
    """An existing OUT is replaced only with --force, and only if msotool wrote it (or it is empty)."""
    if not force:
        raise UsageError("output folder exists (use --force to replace it)", where)
    if not is_ours(path) and any(path.iterdir()):
        raise UsageError(
            f"--force replaces only a folder msotool wrote (no {MARKER} in it); remove it yourself", where
        )


def _remove_partial(tmp: Path) -> None:
    """Remove a ``.partial`` folder if it is ours (a killed run's); refuse anything else of that name."""
    if not (tmp.exists() or tmp.is_symlink()):
        return
    if not is_ours(tmp):
        raise UsageError("exists and was not written by msotool; remove it yourself", str(tmp))
    shutil.rmtree(tmp)


def replace_dir(out: Path, build: Callable[[Path], None]) -> None:
    """Build a new output folder with ``build(tmp)`` and put it in place of ``out`` only once complete."""
    out = Path(out)
    tmp = out.parent / f".{out.name}.partial"
    old = out.parent / f".{out.name}.old"
    try:
        _remove_partial(tmp)
        _remove_partial(old)
        tmp.mkdir(parents=True)
        (tmp / MARKER).write_text(f"written by msotool {__version__}; --force may replace this folder\n")
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror or exc}", str(tmp)) from None
    try:
        build(tmp)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _swap(tmp, out, old)


def _swap(tmp: Path, out: Path, old: Path) -> None:
    """``tmp`` becomes ``out``; a previous ``out`` (ours, checked) is moved aside, then removed."""
    try:
        if out.exists():
            if not is_ours(out) and any(out.iterdir()):
                raise UsageError(
                    f"--force replaces only a folder msotool wrote (no {MARKER} in it)", str(out)
                )
            out.rename(old)
        try:
            tmp.rename(out)
        except OSError:
            if old.exists():
                old.rename(out)  # put the previous output back
            raise
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"cannot put the output in place: {exc.strerror or exc}", str(out)) from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old.exists():
        shutil.rmtree(old)


def safe_name(name: str) -> str:
    """A folder name for a robot name: ASCII letters, digits, ``_ . -``; never ``.``/``..``/hidden; ≤ 64."""
    ascii_name = unicodedata.normalize("NFKD", name).encode("ascii", "ignore").decode()
    safe = _UNSAFE.sub("_", ascii_name).lstrip(".")
    safe = safe[:NAME_MAX] or "robot"
    if safe != name:  # a changed name gets its hash, so that two names never map to one folder
        digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:8]
        safe = f"{safe[: NAME_MAX - 9]}-{digest}"
    return safe


def robot_dirs(names: Iterable[str]) -> dict[str, str]:
    """Robot name → a unique, safe folder name (unique case-insensitively, for macOS and Windows)."""
    out: dict[str, str] = {}
    taken: set[str] = set()
    for name in sorted(names):
        d = safe_name(name)
        n = 1
        while d.lower() in taken:
            n += 1
            d = f"{safe_name(name)[: NAME_MAX - 4]}-{n}"
        taken.add(d.lower())
        out[name] = d
    return out


def check_dirs(dirs: Mapping[str, str]) -> None:
    """Every robot folder name is one plain path component (a guard: a bug here would write outside OUT)."""
    for d in dirs.values():
        if d in ("", ".", "..") or "/" in d or "\\" in d or "\0" in d:
            raise AssertionError(f"unsafe robot folder {d!r}")


__all__ = ["MARKER", "check_out", "is_ours", "replace_dir", "robot_dirs", "safe_name"]
