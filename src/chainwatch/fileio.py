"""Writing files so that nothing recorded is lost, and strict JSON.

Every file chainwatch writes goes to a temporary file beside its target (same folder, so the
same filesystem) and is renamed into place only when it is complete: an interrupted or failed
write leaves the old file as it was and no partial new one.  Several files that belong
together (a CSV recording and its JSON sidecar) are written as one unit by
:func:`atomic_paths`: every part is complete before the first is renamed.

An output path that is also an input of the same command is refused before any work is done
(:func:`check_outputs`), and so is an output whose folder cannot hold a file
(:func:`check_writable`).

JSON written by chainwatch is strict (RFC 8259): ``NaN`` and infinities become ``null``
(:func:`strict_json`).

Examples
--------
>>> import tempfile, pathlib
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> write_text(d / "a.json", strict_json({"x": float("nan"), "y": 1.5}))
PosixPath('...a.json')
>>> (d / "a.json").read_text()
'{"x": null, "y": 1.5}'
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.errors import ChainwatchError, ConfigError

__all__ = [
    "OutputError",
    "atomic_path",
    "atomic_paths",
    "check_command",
    "check_outputs",
    "check_suffix",
    "check_writable",
    "existing_file",
    "json_default",
    "sanitize_json",
    "sha256_file",
    "strict_json",
    "write_bytes",
    "write_text",
]


class OutputError(ChainwatchError, OSError):
    """An output file cannot be written (no space, no permission, a file in the way, ...)."""


def json_default(obj: Any) -> Any:
    """``json.dumps`` default for numpy scalars and arrays and paths (chainwatch files)."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def sanitize_json(obj: Any) -> Any:
    """A copy of ``obj`` with every non-finite float (and numpy value) made JSON-safe:
    NaN and +-inf become ``None``; numpy scalars and arrays become Python values."""
    if isinstance(obj, float | np.floating):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, dict):
        return {(k if isinstance(k, str) else str(k)): sanitize_json(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [sanitize_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return sanitize_json(obj.tolist())
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def strict_json(obj: Any, **kwargs: Any) -> str:
    """``json.dumps`` of ``obj`` as strict JSON: NaN and infinities written as ``null``."""
    return json.dumps(sanitize_json(obj), allow_nan=False, default=json_default, **kwargs)


def _tmp_beside(target: Path) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    return Path(name)


def _mkdir(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"cannot create folder '{folder}': {exc.strerror or exc}") from None


def _why(exc: OSError) -> str:
    """The reason of an OS error in words (``File too large``, ``No space left on device``),
    also for library errors that carry only an errno in their own message."""
    if exc.errno:
        return os.strerror(exc.errno)
    return str(exc.strerror or exc)


def _fsync(path: Path) -> None:
    """Flush a file's (or a folder's) data to the disk, so that a rename is never seen before
    the data it names; a filesystem that cannot (some network or pseudo ones) is let be."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_paths(targets: Iterable[str | Path]) -> Iterator[list[Path]]:
    """Temporary paths beside each target; renamed onto the targets, in order, when the block
    ends without an exception, removed otherwise.

    The caller writes each temporary path completely inside the block.  The old targets stay
    untouched until every part is written, so a failure (an exception, a full disk, SIGTERM
    turned into ``SystemExit``) leaves them as they were.

    Raises
    ------
    OutputError
        If a folder cannot be created or a file cannot be written or renamed (the message
        names the path).
    """
    paths = [Path(t) for t in targets]
    tmps: list[Path] = []
    try:
        for p in paths:
            _mkdir(p.parent)
            try:
                tmps.append(_tmp_beside(p))
            except OSError as exc:
                raise OutputError(f"cannot write '{p}': {exc.strerror or exc}") from None
        try:
            yield list(tmps)
        except OSError as exc:
            if isinstance(exc, ChainwatchError):
                raise
            failed = paths[0]
            for tmp, p in zip(tmps, paths, strict=True):
                if exc.filename is not None and str(exc.filename) == str(tmp):
                    failed = p
            raise OutputError(f"cannot write '{failed}': {_why(exc)}; nothing was replaced (an "
                              "old file there is as it was)") from None
        for tmp, p in zip(tmps, paths, strict=True):
            try:
                if tmp.is_file():
                    # mkstemp makes files 0600: give the new file the usual permissions
                    umask = os.umask(0)
                    os.umask(umask)
                    os.chmod(tmp, 0o666 & ~umask)
                    _fsync(tmp)
                os.replace(tmp, p)
            except OSError as exc:
                raise OutputError(f"cannot write '{p}': {_why(exc)}") from None
        for folder in {p.parent for p in paths}:
            _fsync(folder)
    finally:
        for tmp in tmps:
            with contextlib.suppress(OSError):
                tmp.unlink()


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """One temporary path beside ``target``, renamed onto it on success (see
    :func:`atomic_paths`)."""
    with atomic_paths([target]) as (tmp,):
        yield tmp


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return path


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; return the path."""
    return write_bytes(path, text.encode("utf-8"))


def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()


def check_outputs(inputs: Iterable[str | Path | None], outputs: Iterable[str | Path | None],
                  *, names: Iterable[str] | None = None) -> None:
    """Refuse an output that is one of the inputs (the same file, by any path).

    ``names`` gives the option name of each output for the message (default ``--out``).

    Raises
    ------
    ConfigError
        Naming the output and the input it would overwrite.
    """
    ins = [Path(p) for p in inputs if p is not None]
    outs = list(outputs)
    labels = list(names) if names is not None else ["--out"] * len(outs)
    for label, out in zip(labels, outs, strict=True):
        if out is None:
            continue
        o = Path(out)
        for i in ins:
            if _same(o, i):
                raise ConfigError(f"{label} '{out}': is an input of this command ('{i}'); "
                                  "write the output to another file")


def check_writable(path: str | Path, label: str = "--out") -> None:
    """Refuse an output path that cannot be written: a folder in its place, a file where a
    folder of it should be, or a folder that does not take new files (no permission, a
    read-only or pseudo filesystem).  Creates no file and no folder.

    Raises
    ------
    ConfigError
        Naming the option and what is wrong.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{label} '{path}': is a folder, give a file name")
    parent = p.parent
    while not parent.exists():
        if parent == parent.parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise ConfigError(f"{label} '{path}': '{parent}' is a file, not a folder")
    try:
        fs = os.statvfs(parent)
    except OSError as exc:
        raise ConfigError(f"{label} '{path}': folder '{parent}' cannot be used "
                          f"({exc.strerror or exc})") from None
    real = str(parent.resolve())
    pseudo = real in ("/proc", "/sys", "/dev") or real.startswith(("/proc/", "/sys/", "/dev/"))
    if pseudo and not real.startswith("/dev/shm"):
        raise ConfigError(f"{label} '{path}': '{parent}' is a pseudo filesystem, not a place "
                          "for files")
    if not os.access(parent, os.W_OK | os.X_OK) or fs.f_flag & os.ST_RDONLY:
        raise ConfigError(f"{label} '{path}': folder '{parent}' is not writable")


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (read in blocks: any size)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def existing_file(name_or_path: str | Path | None) -> Path | None:
    """The file an argument names, when it is an existing file (a conveyor TOML, a
    recording); None otherwise (a preset name, nothing)."""
    if name_or_path is None:
        return None
    p = Path(name_or_path)
    return p if p.is_file() else None


def check_suffix(path: str | Path | None, suffixes: Sequence[str], label: str = "--out",
                 what: str = "file") -> None:
    """Refuse an output whose name does not end in one of ``suffixes`` (case-insensitive),
    before any work is done.

    Raises
    ------
    ConfigError
        Naming the option, the path and the suffixes it takes.
    """
    if path is None:
        return
    suffix = Path(path).suffix.lower()
    if suffix not in {s.lower() for s in suffixes}:
        names = ", ".join(suffixes[:-1]) + (" or " if len(suffixes) > 1 else "") + suffixes[-1]
        raise ConfigError(f"{label} '{path}': a {what} must end in {names} (got "
                          f"'{suffix or 'no suffix'}')")


def check_command(inputs: Iterable[str | Path | None],
                  outputs: Iterable[tuple[str, str | Path | None]]) -> None:
    """All the checks of a command's files before any work is done: every output (option
    label, path; None for an option not given) can be written (:func:`check_writable`), none
    is an input (:func:`check_outputs`), and no two outputs are the same file.

    Raises
    ------
    ConfigError
        Naming the option and what is wrong.
    """
    outs = [(label, Path(p)) for label, p in outputs if p is not None]
    for label, p in outs:
        check_writable(p, label)
    check_outputs(inputs, [p for _, p in outs], names=[label for label, _ in outs])
    for i, (label, p) in enumerate(outs):
        for other, q in outs[:i]:
            if _same(p, q):
                raise ConfigError(f"{label} '{p}': is also the file of {other} ('{q}'); "
                                  "give each output its own file")
