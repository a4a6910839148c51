"""On-disk cache of designs (observer gains, covariances) keyed by everything they depend on.

A design is a pure function of its inputs (model matrices, sensor layout, sample interval,
noise settings, design options) and of the code and libraries that compute it.  The cache
stores its arrays in one ``.npz`` file per design under

* ``$CHAINWATCH_CACHE_DIR`` if set (``off``, ``0``, ``no``, ``none`` or ``false`` disables the
  cache), else
* ``$XDG_CACHE_HOME/chainwatch``, else ``~/.cache/chainwatch``.

The key is the SHA-256 of a canonical encoding of the inputs (:func:`fingerprint`): arrays by
dtype, shape and bytes, floats exactly (``float.hex``), sparse matrices in canonical CSR form,
dataclasses by their fields.  The caller includes a version string of its design code and
the library versions that compute it, so a changed algorithm never reads an old entry.

An entry is written atomically (:func:`chainwatch.fileio.atomic_path`) and holds a manifest
with its kind, its key and a SHA-256 of every array.  On reading, an entry that cannot be
parsed, whose manifest does not match the key asked for, or whose arrays do not match their
checksums, is ignored with a :class:`~chainwatch.errors.CacheWarning` (one line naming the
file and what is wrong) and the design is computed afresh and stored again: a cached result
is either the bytes that were stored or not used at all.  Arrays come back bit-identical, so
a cached design gives the same numbers as the fresh one.  A cache folder that cannot be
written gives a warning and the command goes on without storing.

The folder is kept below :data:`DEFAULT_MAX_BYTES` (1 GiB; an observer of 292 states takes
2.1 MB): after a store, the entries used longest ago (by modification time, refreshed on
every hit) are removed until it fits.

Examples
--------
>>> import numpy as np, tempfile
>>> cache = DesignCache(tempfile.mkdtemp())
>>> key = cache.key("demo", {"x": np.arange(3.0), "rate_hz": 1000.0})
>>> cache.load("demo", key) is None
True
>>> _ = cache.store("demo", key, {"y": np.ones(2)})
>>> cache.load("demo", key)["y"]
array([1., 1.])
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from chainwatch.errors import CacheWarning, ChainwatchError
from chainwatch.fileio import atomic_path, strict_json

__all__ = ["CACHE_ENV", "DesignCache", "cache_dir", "default_cache", "fingerprint"]

#: Environment variable naming the cache folder, or disabling the cache.
CACHE_ENV = "CHAINWATCH_CACHE_DIR"
#: Values of :data:`CACHE_ENV` (case-insensitive) that disable the cache.
OFF_VALUES = frozenset({"off", "0", "no", "none", "false", "disabled"})
#: Manifest format of an entry.
ENTRY_FORMAT = "chainwatch-cache-1"
_MANIFEST = "__manifest__"
#: Size (bytes) above which the least recently used entries are removed after a store.
DEFAULT_MAX_BYTES = 1 << 30


def cache_dir(environ: Mapping[str, str] | None = None) -> Path | None:
    """The cache folder from the environment (see the module docstring); None if disabled."""
    env = os.environ if environ is None else environ
    value = env.get(CACHE_ENV, "").strip()
    if value.lower() in OFF_VALUES:
        return None
    if value:
        return Path(value).expanduser()
    xdg = env.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "chainwatch"


def _encode(obj: Any, h: Any) -> None:
    """Feed a canonical, type-tagged encoding of ``obj`` into the hash ``h``."""
    if obj is None:
        h.update(b"N")
    elif isinstance(obj, bool | np.bool_):
        h.update(b"B1" if obj else b"B0")
    elif isinstance(obj, int | np.integer):
        h.update(b"I" + str(int(obj)).encode() + b";")
    elif isinstance(obj, float | np.floating):
        h.update(b"F" + float(obj).hex().encode() + b";")
    elif isinstance(obj, complex | np.complexfloating):
        h.update(b"C" + complex(obj).real.hex().encode() + b"," + complex(obj).imag.hex().encode()
                 + b";")
    elif isinstance(obj, str):
        data = obj.encode()
        h.update(b"S" + str(len(data)).encode() + b":" + data)
    elif isinstance(obj, bytes):
        h.update(b"Y" + str(len(obj)).encode() + b":" + obj)
    elif isinstance(obj, np.ndarray):
        a = _contiguous(obj)
        if a.dtype == object:
            raise TypeError("fingerprint: object arrays are not supported")
        h.update(b"A" + a.dtype.str.encode() + str(a.shape).encode() + b":")
        h.update(a.tobytes())
    elif hasattr(obj, "tocsr") and hasattr(obj, "nnz"):  # scipy sparse, canonical CSR
        m = obj.tocsr(copy=True)
        m.sum_duplicates()
        m.sort_indices()
        h.update(b"P" + str(m.shape).encode())
        for part in (m.data, m.indices.astype(np.int64), m.indptr.astype(np.int64)):
            _encode(np.asarray(part), h)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(b"D" + type(obj).__qualname__.encode() + b"{")
        for f in dataclasses.fields(obj):
            _encode(f.name, h)
            _encode(getattr(obj, f.name), h)
        h.update(b"}")
    elif isinstance(obj, Mapping):
        h.update(b"M" + str(len(obj)).encode() + b"{")
        for k in sorted(obj, key=str):
            _encode(str(k), h)
            _encode(obj[k], h)
        h.update(b"}")
    elif isinstance(obj, list | tuple):
        h.update(b"L" + str(len(obj)).encode() + b"[")
        for item in obj:
            _encode(item, h)
        h.update(b"]")
    else:
        raise TypeError(f"fingerprint: cannot encode a {type(obj).__name__}")


def _contiguous(a: Any) -> np.ndarray:
    """``a`` as a C-contiguous array of the same shape (0-d stays 0-d)."""
    a = np.asarray(a)
    return a if a.flags.c_contiguous else a.copy(order="C")


def fingerprint(obj: Any) -> str:
    """SHA-256 (hex) of a canonical encoding of ``obj``: None, bool, int, float (exact),
    complex, str, bytes, numpy arrays (dtype, shape, bytes), scipy sparse matrices (canonical
    CSR), dataclasses (their fields), mappings (sorted keys) and sequences of these."""
    h = hashlib.sha256()
    _encode(obj, h)
    return h.hexdigest()


def _array_digest(a: np.ndarray) -> str:
    return fingerprint(np.asarray(a))


class DesignCache:
    """A folder of cached designs (see the module docstring).

    Parameters
    ----------
    root : path
        The cache folder (created on the first store).
    max_bytes : int or None
        Size the folder is kept below (least recently used entries removed first); None
        keeps everything.
    on_note : callable, optional
        Called with each one-line note (an entry ignored, an entry not stored) instead of
        issuing it as a :class:`~chainwatch.errors.CacheWarning`.
    """

    def __init__(self, root: str | Path, max_bytes: int | None = DEFAULT_MAX_BYTES,
                 on_note: Callable[[str], Any] | None = None) -> None:
        self.root = Path(root)
        self.max_bytes = max_bytes
        self.on_note = on_note

    def _note(self, text: str) -> None:
        if self.on_note is not None:
            self.on_note(text)
        else:
            warnings.warn(text, CacheWarning, stacklevel=4)

    def __repr__(self) -> str:
        return f"DesignCache({str(self.root)!r})"

    def key(self, kind: str, parts: Mapping[str, Any]) -> str:
        """The key (hex SHA-256) of a design of ``kind`` with inputs ``parts``."""
        return fingerprint({"kind": kind, "parts": parts})

    def path(self, kind: str, key: str) -> Path:
        """The entry file of ``kind`` and ``key``."""
        return self.root / kind / f"{key}.npz"

    def load(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        """The arrays stored for ``key``, or None if there is no usable entry.

        An entry that cannot be read or does not verify is ignored with a
        :class:`~chainwatch.errors.CacheWarning`.
        """
        path = self.path(kind, key)
        if not path.is_file():
            return None
        try:
            arrays = self._read(path, kind, key)
        except Exception as exc:  # a corrupt file can fail in any layer (zip, npy, json)
            self._note(f"{kind} cache: entry {path} ignored ({_reason(exc)}); computed afresh")
            return None
        with contextlib.suppress(OSError):  # recently used: kept longest by the pruning
            os.utime(path)
        return arrays

    @staticmethod
    def _read(path: Path, kind: str, key: str) -> dict[str, np.ndarray]:
        with np.load(path, allow_pickle=False) as npz:
            names = set(npz.files)
            if _MANIFEST not in names:
                raise ValueError("no manifest")
            manifest = json.loads(bytes(npz[_MANIFEST]).decode("utf-8"))
            if manifest.get("format") != ENTRY_FORMAT:
                raise ValueError(f"format {manifest.get('format')!r}, expected {ENTRY_FORMAT!r}")
            if manifest.get("kind") != kind or manifest.get("key") != key:
                raise ValueError("its key does not match the design asked for")
            digests = manifest.get("arrays")
            if not isinstance(digests, dict) or set(digests) != names - {_MANIFEST}:
                raise ValueError("its arrays do not match its manifest")
            out = {}
            for name, digest in digests.items():
                arr = npz[name]
                if _array_digest(arr) != digest:
                    raise ValueError(f"array '{name}' does not match its checksum")
                out[name] = arr
        return out

    def store(self, kind: str, key: str, arrays: Mapping[str, np.ndarray],
              about: Mapping[str, Any] | None = None) -> Path | None:
        """Store ``arrays`` for ``key`` atomically; return the entry file, or None (with a
        :class:`~chainwatch.errors.CacheWarning`) if it cannot be written.  ``about`` is a
        JSON-ready description kept in the manifest for people reading the folder."""
        if _MANIFEST in arrays:
            raise ValueError(f"array name {_MANIFEST!r} is reserved")
        clean = {name: _contiguous(a) for name, a in arrays.items()}
        manifest = {"format": ENTRY_FORMAT, "kind": kind, "key": key,
                    "arrays": {name: _array_digest(a) for name, a in clean.items()},
                    "about": dict(about or {})}
        text = strict_json(manifest, sort_keys=True).encode("utf-8")
        buf = io.BytesIO()
        np.savez(buf, **clean, **{_MANIFEST: np.frombuffer(text, dtype=np.uint8)})
        path = self.path(kind, key)
        try:
            with atomic_path(path) as tmp:
                with open(tmp, "wb") as f:
                    f.write(buf.getbuffer())
        except (OSError, ChainwatchError) as exc:
            self._note(f"{kind} cache: cannot store {path} ({_reason(exc)}); going on without "
                       f"it (set {CACHE_ENV} to a writable folder, or to 'off')")
            return None
        self._prune(keep=path)
        return path

    def entries(self) -> list[Path]:
        """Every entry file, least recently used first."""
        found = []
        for p in self.root.glob("*/*.npz"):
            with contextlib.suppress(OSError):
                found.append((p.stat().st_mtime_ns, p))
        return [p for _, p in sorted(found)]

    def _prune(self, keep: Path) -> None:
        """Remove the least recently used entries (never ``keep``) until the folder holds
        at most ``max_bytes``."""
        if self.max_bytes is None:
            return
        sized = []
        for p in self.entries():
            with contextlib.suppress(OSError):
                sized.append((p, p.stat().st_size))
        total = sum(size for _, size in sized)
        for p, size in sized:
            if total <= self.max_bytes:
                break
            if p == keep:
                continue
            with contextlib.suppress(OSError):
                p.unlink()
                total -= size


def _reason(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 160 else text[:157] + "..."


def default_cache(on_note: Callable[[str], Any] | None = None) -> DesignCache | None:
    """The cache of :func:`cache_dir` (from the environment), or None if it is disabled;
    ``on_note`` as for :class:`DesignCache`."""
    root = cache_dir()
    return DesignCache(root, on_note=on_note) if root is not None else None
