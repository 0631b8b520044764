"""Built casadi Functions kept across processes.

Building a family of casadi expression graphs costs a process start more than loading their
compiled code: the estimator's eleven kernels take about 0.28 s to build and 0.04 s to read
back from casadi's serialization. :func:`cached_functions` keeps each family's serialized
Functions in :func:`~tpf_offboard.core.compiled.cache_dir`, keyed by everything the graphs can
depend on:

* the family's name and the builder's inputs, encoded exactly (:func:`canonical`: dataclasses
  field by field, floats by their hexadecimal form; a type it cannot encode exactly means no
  caching, never a wrong hit);
* the source of every module of this package (any change of the code rebuilds);
* the versions of casadi, numpy and Python.

A deserialized Function is the same graph (its serialization round-trips to the same text and
generates the same C), so the results are the same to the bit. An unreadable, corrupt or
missing entry costs a rebuild; an entry that cannot be written costs nothing but the next
start's rebuild.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import logging
import math
import platform
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .compiled import cache_dir, write_text_atomically

log = logging.getLogger(__name__)

#: bump when the layout of an entry changes
_ENTRY_VERSION = 1


class NotCanonical(TypeError):
    """A builder input of a type that :func:`canonical` does not encode exactly."""


@dataclass(frozen=True)
class BuiltFunction:
    """A casadi Function and its serialization (the compiled-code index's key: passing it on
    spares serializing the Function again)."""

    function: ca.Function
    serialized: str


def canonical(obj: object) -> str:
    """An exact, deterministic text of ``obj`` for a cache key.

    Parameters
    ----------
    obj : object
        None, bool, int, float, str, a tuple or list of these, a mapping with str keys, a numpy
        array, or a dataclass whose fields are these.

    Returns
    -------
    str
        Equal texts for equal values (floats by ``float.hex``: no rounding in the key).

    Raises
    ------
    NotCanonical
        For any other type.
    """
    if obj is None or isinstance(obj, (bool, int, str)):
        return f"{type(obj).__name__}:{obj!r}"
    if isinstance(obj, float):
        return "float:" + (obj.hex() if math.isfinite(obj) else repr(obj))
    if isinstance(obj, (tuple, list)):
        return f"{type(obj).__name__}(" + ",".join(canonical(v) for v in obj) + ")"
    if isinstance(obj, Mapping):
        items = sorted(obj.items(), key=lambda kv: str(kv[0]))
        if not all(isinstance(k, str) for k, _ in items):
            raise NotCanonical("mapping with a key that is not a str")
        return "map(" + ",".join(f"{k!r}={canonical(v)}" for k, v in items) + ")"
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return f"ndarray({a.dtype.str},{a.shape},{a.tobytes().hex()})"
    if isinstance(obj, (np.floating, np.integer, np.bool_)):
        return canonical(obj.item())
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        cls = type(obj)
        fields = ",".join(f"{f.name}={canonical(getattr(obj, f.name))}"
                          for f in dataclasses.fields(obj))
        return f"{cls.__module__}.{cls.__qualname__}({fields})"
    raise NotCanonical(f"cannot key a {type(obj).__name__} exactly")


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """The hash of every module of this package (relative path and bytes), and of the versions
    of casadi, numpy and Python: what a built graph can depend on besides its inputs.

    Returns
    -------
    str
        Hex digest.
    """
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        h.update(p.relative_to(root).as_posix().encode())
        h.update(b"\0")
        h.update(p.read_bytes())
        h.update(b"\0")
    h.update("\0".join([ca.CasadiMeta.version(), np.__version__, platform.python_version(),
                        str(_ENTRY_VERSION)]).encode())
    return h.hexdigest()


def cached_functions(kind: str, inputs: tuple[object, ...],
                     build: Callable[[], Mapping[str, ca.Function]]) -> dict[str, BuiltFunction]:
    """The Functions ``build()`` returns, from the cache when an entry of the same key exists.

    Parameters
    ----------
    kind : str
        Name of the family (a file-name stem: letters, digits, ``-`` and ``_``).
    inputs : tuple
        Everything ``build`` depends on besides this package's code (see :func:`canonical`).
    build : callable
        ``() -> {name: casadi.Function}``.

    Returns
    -------
    dict of str to BuiltFunction
        By the names of ``build``'s result.
    """
    try:
        key_text = "\0".join([kind, canonical(inputs), source_digest()])
    except (NotCanonical, OSError) as exc:
        log.debug("%s: not cached (%s)", kind, exc)
        return _serialized(build())
    key = hashlib.sha256(key_text.encode()).hexdigest()[:24]
    path = cache_dir() / f"{kind}-{key}.functions.json"
    hit = _read(path)
    if hit is not None:
        return hit
    built = _serialized(build())
    _write(path, built)
    return built


def _serialized(fns: Mapping[str, ca.Function]) -> dict[str, BuiltFunction]:
    return {name: BuiltFunction(f, f.serialize()) for name, f in fns.items()}


def _read(path: Path) -> dict[str, BuiltFunction] | None:
    """The entry at ``path``, or None (absent, unreadable, corrupt)."""
    try:
        d = json.loads(path.read_text(encoding="ascii"))
        return {str(name): BuiltFunction(ca.Function.deserialize(text), text)
                for name, text in d.items()}
    except (OSError, ValueError, RuntimeError, AttributeError, TypeError) as exc:
        if path.exists():
            log.warning("%s: unreadable (%s); building again", path.name, exc)
        return None


def _write(path: Path, built: Mapping[str, BuiltFunction]) -> None:
    """Write the entry atomically (processes that start together may write the same one)."""
    write_text_atomically(path, json.dumps({name: b.serialized for name, b in built.items()}),
                          prefix=".functions-")
