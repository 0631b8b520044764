"""casadi Functions as compiled C, called through ctypes with preallocated buffers.

casadi's own Python call of a small Function costs about 15-20 us, almost all of it argument
conversion (numpy -> DM -> numpy); the generated C of the same Function runs in about 1 us. This
module generates C for a Function (outputs densified), compiles it with the system C compiler
into a shared library cached by the SHA-256 of the generated source and the compiler command, and
loads it with ctypes. A call copies the inputs into preallocated float64 buffers, calls the
``casadi_f0``-style entry ``int f(const double** arg, double** res, long long* iw, double* w,
int mem)`` with prebuilt pointer arrays, and returns the preallocated output buffers.

Environment:

* ``TPF_NO_COMPILE=1``: never compile (callers fall back to casadi's virtual machine);
* ``CC``: the C compiler (default ``gcc``, else ``cc``);
* ``TPF_CACHE_DIR``: where the libraries go (default ``$XDG_CACHE_HOME/tpf-offboard`` or
  ``~/.cache/tpf-offboard``).

Compilation is safe under concurrency (Monte Carlo workers, flights starting together): one
process compiles a library while the others wait on its lock file, into a temporary name renamed
into place atomically. A small index entry per Function (keyed by its serialization) names its
library, so a later process loads it without generating the source again.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import json
import logging
import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import numpy.typing as npt

log = logging.getLogger(__name__)

#: what a compiled Function takes: arrays, sequences of floats, scalars
ArrayLike = npt.ArrayLike

#: flags: position independent, no FMA contraction and no fast-math (so that the results equal
#: casadi's virtual machine to rounding: same operations in the same order, whatever the
#: optimisation level). -O1, not -O2: gcc takes 1.7x less time over the generated code (the
#: estimator's kernels 13 s against 30 s of CPU, which a fresh machine pays at its first
#: flight) and the kernels run 0.1-0.6 us slower each (about 2 us a call, a few microseconds
#: a control period)
CFLAGS = ("-O1", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math")


class CompilerUnavailable(RuntimeError):
    """No usable C compiler (or compilation disabled, or it failed); the message says which."""


def cache_dir() -> Path:
    """Directory of the compiled libraries (created on demand).

    Returns
    -------
    pathlib.Path
        ``$TPF_CACHE_DIR``, else ``$XDG_CACHE_HOME/tpf-offboard``, else
        ``~/.cache/tpf-offboard``.
    """
    env = os.environ.get("TPF_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "tpf-offboard"


def find_compiler() -> str | None:
    """The C compiler to use.

    Returns
    -------
    str or None
        Its path; None when none is found or ``TPF_NO_COMPILE`` is set.
    """
    if os.environ.get("TPF_NO_COMPILE", "") not in ("", "0"):
        return None
    cc = os.environ.get("CC")
    candidates = [cc] if cc else ["gcc", "cc"]
    for c in candidates:
        exe = shutil.which(shlex.split(c)[0]) if c else None
        if exe is not None:
            return exe
    return None


def dense_function(f: ca.Function, name: str | None = None) -> ca.Function:
    """The same map with dense outputs (generated C writes nonzeros only).

    Parameters
    ----------
    f : casadi.Function
        An SX Function of dense inputs.
    name : str, optional
        Name of the result (default ``f``'s).

    Returns
    -------
    casadi.Function

    Raises
    ------
    ValueError
        An input of ``f`` is sparse.
    """
    for i in range(f.n_in()):
        if not f.sparsity_in(i).is_dense():
            raise ValueError(f"{f.name()}: input {f.name_in(i)} is sparse")
    args = f.sx_in()
    outs = f.call(args)
    return ca.Function(name or f.name(), args, [ca.densify(o) for o in outs],
                       f.name_in(), f.name_out(), {"cse": True})


def generate_source(f: ca.Function) -> str:
    """C source of ``f`` (casadi's code generator, no main, no MEX).

    Parameters
    ----------
    f : casadi.Function
        The Function.

    Returns
    -------
    str
        The C source, entry point named as ``f``.
    """
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False, "with_mem": False,
                                                 "casadi_int": "long long",
                                                 "casadi_real": "double"})
        cg.add(f)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            cg.generate()
        finally:
            os.chdir(cwd)
        return (Path(tmp) / f"{f.name()}.c").read_text()


def build_library(source: str, stem: str, cc: str | None = None) -> Path:
    """Compile ``source`` to a shared library in :func:`cache_dir`, reused when the source and
    the compiler command are unchanged.

    Parameters
    ----------
    source : str
        C source (:func:`generate_source`).
    stem : str
        File name stem of the library.
    cc : str, optional
        Compiler (default :func:`find_compiler`).

    Returns
    -------
    pathlib.Path
        The library.

    Raises
    ------
    CompilerUnavailable
        No compiler, or it failed (the message has its error output).
    """
    cc = cc or find_compiler()
    if cc is None:
        raise CompilerUnavailable("no C compiler (TPF_NO_COMPILE set, or neither $CC nor gcc/cc "
                                  "found)")
    flags = list(CFLAGS)
    key = hashlib.sha256("\0".join([source, cc, *flags]).encode()).hexdigest()[:24]
    out_dir = cache_dir()
    lib = out_dir / f"{stem}-{key}.so"
    if lib.exists():
        return lib
    out_dir.mkdir(parents=True, exist_ok=True)
    # one compiler run per library: a process that finds another compiling it waits for that
    # one (two flights starting together on a fresh machine compile the same kernels)
    with _compile_lock(out_dir / f".{stem}-{key}.lock"):
        if lib.exists():
            return lib
        _compile(source, stem, cc, flags, out_dir, lib)
    return lib


@contextlib.contextmanager
def _compile_lock(path: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``path`` (none where the file cannot be opened: then two
    processes may both compile, which is only slower)."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError:
        yield
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def _compile(source: str, stem: str, cc: str, flags: list[str], out_dir: Path,
             lib: Path) -> None:
    """Compile ``source`` into ``lib`` through a temporary name (an atomic rename)."""
    fd, tmp_c = tempfile.mkstemp(suffix=".c", prefix=f"{stem}-", dir=out_dir)
    tmp_so = tmp_c[:-2] + ".so"
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(source)
        try:
            proc = subprocess.run([cc, *flags, "-o", tmp_so, tmp_c, "-lm"],
                                  capture_output=True, text=True, timeout=300)
        except OSError as exc:
            raise CompilerUnavailable(f"cannot run {cc}: {exc}") from exc
        if proc.returncode != 0:
            raise CompilerUnavailable(f"{cc} failed ({proc.returncode}): {proc.stderr[-2000:]}")
        os.replace(tmp_so, lib)
    finally:
        for p in (tmp_c, tmp_so):
            with contextlib.suppress(FileNotFoundError):
                os.unlink(p)


@dataclass(frozen=True)
class Signature:
    """Shapes of a Function's inputs and outputs (rows, columns)."""

    name: str
    inputs: tuple[tuple[int, int], ...]
    outputs: tuple[tuple[int, int], ...]


@dataclass(frozen=True)
class _IndexEntry:
    """What loading a cached library needs without generating its source: its file name in
    :func:`cache_dir`, the densified Function's shapes and its work sizes (sz_arg, sz_res,
    sz_iw, sz_w)."""

    library: str
    signature: Signature
    sizes: tuple[int, int, int, int]


#: bump when the index entry's layout or the generation of the source changes
_INDEX_VERSION = 1


def _index_path(f: ca.Function, cc: str, serialized: str | None = None) -> Path:
    """Where the index entry of ``f`` compiled by ``cc`` lives: the hash of its serialization
    (``serialized`` when the caller has it), casadi's version (its code generator) and the
    compiler command."""
    text = "\0".join([f.serialize() if serialized is None else serialized,
                      ca.CasadiMeta.version(), cc, *CFLAGS, str(_INDEX_VERSION)])
    key = hashlib.sha256(text.encode()).hexdigest()[:24]
    return cache_dir() / f"{f.name()}-{key}.index.json"


def _read_index(path: Path) -> _IndexEntry | None:
    """The entry at ``path`` whose library exists, or None (absent, unreadable, stale)."""
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
        sig = d["signature"]
        entry = _IndexEntry(
            library=str(d["library"]),
            signature=Signature(str(sig["name"]),
                                tuple((int(r), int(c)) for r, c in sig["inputs"]),
                                tuple((int(r), int(c)) for r, c in sig["outputs"])),
            sizes=(int(d["sizes"][0]), int(d["sizes"][1]), int(d["sizes"][2]),
                   int(d["sizes"][3])))
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None
    if "/" in entry.library or not (cache_dir() / entry.library).is_file():
        return None
    return entry


def _write_index(path: Path, entry: _IndexEntry) -> None:
    """Write ``entry`` atomically (concurrent processes may write the same one); a cache that
    cannot be written only costs the next start the code generation."""
    text = json.dumps({"library": entry.library, "sizes": list(entry.sizes),
                       "signature": {"name": entry.signature.name,
                                     "inputs": [list(s) for s in entry.signature.inputs],
                                     "outputs": [list(s) for s in entry.signature.outputs]}})
    write_text_atomically(path, text, prefix=".index-")


def write_text_atomically(path: Path, text: str, prefix: str) -> None:
    """Write ``text`` to ``path`` through a temporary file beside it and a rename, so that a
    reader never sees half a file (processes that start together may write the same entry);
    a cache that cannot be written is no error (its next reader builds again).

    Parameters
    ----------
    path : pathlib.Path
        The file (its folder is created if missing).
    text : str
        The contents (UTF-8).
    prefix : str
        The temporary file's name prefix (a hidden name, e.g. ``".index-"``).
    """
    with contextlib.suppress(OSError):
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(suffix=".tmp", prefix=prefix, dir=path.parent)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                fh.write(text)
            os.replace(tmp, path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)


class CompiledFunction:
    """A compiled casadi Function. ``f(*inputs)`` returns the outputs as numpy arrays of the
    Function's shapes (a column vector comes back 1-D); the arrays are the preallocated output
    buffers, overwritten by the next call: copy what you keep.

    For the lowest overhead write into :attr:`inputs` yourself and call :meth:`call`.

    Parameters
    ----------
    f : casadi.Function
        The Function (densified here).
    cc : str, optional
        The C compiler command (default: the first found).
    serialized : str, optional
        ``f.serialize()``, where the caller has it (see
        :class:`~tpf_offboard.core.buildcache.BuiltFunction`).
    """

    def __init__(self, f: ca.Function, cc: str | None = None,
                 serialized: str | None = None) -> None:
        cc = cc or find_compiler()
        if cc is None:
            raise CompilerUnavailable("no C compiler (TPF_NO_COMPILE set, or neither $CC nor "
                                      "gcc/cc found)")
        # A library built before for the same Function is found through its index entry,
        # keyed by the Function's serialization (which fixes the generated C): a process
        # start then skips the densified copy and the code generator (about 25 ms a kernel,
        # a quarter of the companion's start-up).
        index = _index_path(f, cc, serialized)
        entry = _read_index(index)
        if entry is None:
            fd = dense_function(f)
            entry = _IndexEntry(
                library=build_library(generate_source(fd), fd.name(), cc).name,
                signature=Signature(
                    fd.name(),
                    tuple((fd.size1_in(i), fd.size2_in(i)) for i in range(fd.n_in())),
                    tuple((fd.size1_out(i), fd.size2_out(i)) for i in range(fd.n_out()))),
                sizes=(fd.sz_arg(), fd.sz_res(), fd.sz_iw(), fd.sz_w()))
            _write_index(index, entry)
        self.signature = entry.signature
        self.library_path = cache_dir() / entry.library
        self._lib = ctypes.CDLL(str(self.library_path))
        entry_fn = getattr(self._lib, self.signature.name)
        entry_fn.restype = ctypes.c_int
        entry_fn.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._entry = entry_fn
        # Fortran order: casadi stores column-major
        self._inputs = [np.zeros(s, order="F") for s in self.signature.inputs]
        self._outputs = [np.zeros(s, order="F") for s in self.signature.outputs]
        #: input buffers (a column vector as 1-D), written before :meth:`call`
        self.inputs = [_vector_view(a) for a in self._inputs]
        #: output buffers (a column vector as 1-D), overwritten by each call
        self.outputs = [_vector_view(o) for o in self._outputs]
        sz_arg, sz_res, sz_iw, sz_w = entry.sizes
        n_arg, n_res = max(sz_arg, 1), max(sz_res, 1)
        self._arg = (ctypes.c_void_p * n_arg)(*[a.ctypes.data for a in self._inputs])
        self._res = (ctypes.c_void_p * n_res)(*[o.ctypes.data for o in self._outputs])
        self._iw = np.zeros(max(sz_iw, 1), dtype=np.int64)
        self._w = np.zeros(max(sz_w, 1))
        self._args = (ctypes.cast(self._arg, ctypes.c_void_p), ctypes.cast(self._res,
                      ctypes.c_void_p), ctypes.c_void_p(self._iw.ctypes.data),
                      ctypes.c_void_p(self._w.ctypes.data), 0)

    def call(self) -> None:
        """Evaluate on the current contents of :attr:`inputs` into :attr:`outputs`."""
        if self._entry(*self._args) != 0:
            raise RuntimeError(f"{self.signature.name}: evaluation failed")

    def __call__(self, *args: ArrayLike) -> list[np.ndarray]:
        """Evaluate on ``args``.

        Parameters
        ----------
        *args : array_like
            One value per input, of the input's shape.

        Returns
        -------
        list of numpy.ndarray
            The output buffers (overwritten by the next call).
        """
        for buf, a in zip(self.inputs, args, strict=True):
            buf[...] = a  # vectors (1-D) and scalars (0-d) as they come; matrices (n, m)
        self.call()
        return self.outputs


def _vector_view(a: np.ndarray) -> np.ndarray:
    """A 1x1 buffer as 0-d, a column vector as 1-D, a matrix as it is (views)."""
    if a.shape == (1, 1):
        return a.reshape(())
    return a.reshape(-1, order="F") if a.shape[1] == 1 else a


class FastCall:
    """A drop-in for calling a casadi Function numerically: ``f(*args)`` returns fresh arrays
    (one output: the array; several: a list) computed by the compiled C of ``f``, compiled at
    the first call (so that unused Functions cost nothing); ``f`` itself, on casadi's virtual
    machine, where it cannot be compiled (warned once).

    Parameters
    ----------
    f : casadi.Function
        The Function.
    what : str
        What it is, for the warning when it cannot be compiled.
    serialized : str, optional
        ``f.serialize()``, where the caller has it (the compiled-code index's key).
    """

    def __init__(self, f: ca.Function, what: str, serialized: str | None = None) -> None:
        self._f = f
        self._what = what
        self._serialized = serialized
        self._cf: CompiledFunction | None = None
        self._fallback = False

    def __call__(self, *args: ArrayLike) -> Any:
        """Evaluate on ``args``.

        Parameters
        ----------
        *args : array_like
            One value per input.

        Returns
        -------
        numpy.ndarray or list of numpy.ndarray
            The output (one) or outputs (several), fresh arrays.
        """
        cf = self._cf
        if cf is None:
            if self._fallback:
                return self._virtual(args)
            cf = try_compile(self._f, self._what, self._serialized)
            if cf is None:
                self._fallback = True
                return self._virtual(args)
            self._cf = cf
        # CompiledFunction.__call__ inlined (one frame less): the estimator makes about 15 of
        # these calls a control period
        for buf, a in zip(cf.inputs, args, strict=True):
            buf[...] = a
        cf.call()
        outs = cf.outputs
        if len(outs) == 1:
            return outs[0].copy()
        return [o.copy() for o in outs]

    def prepare(self) -> None:
        """Compile (or load from the cache) now rather than at the first call, which would stall
        that call by the compiler's run (milliseconds from the cache, seconds for gcc)."""
        if self._cf is None and not self._fallback:
            self._cf = try_compile(self._f, self._what, self._serialized)
            self._fallback = self._cf is None

    def _virtual(self, args: tuple[ArrayLike, ...]) -> Any:
        """casadi's virtual machine, with the compiled path's argument and result types (numpy
        arrays: a column vector 1-D, a scalar 0-d)."""
        res = self._f(*[np.asarray(a, dtype=float) for a in args])
        outs = [_vector_view(np.array(r, dtype=float, order="F"))
                for r in (res if isinstance(res, (list, tuple)) else [res])]
        return outs[0] if len(outs) == 1 else outs


def fast_call(f: ca.Function, what: str, serialized: str | None = None) -> Any:
    """:class:`FastCall` of ``f``: same call, same results, 5-10x cheaper where compiled.

    Parameters
    ----------
    f : casadi.Function
        The Function.
    what : str
        What it is, for the warning where it cannot be compiled.
    serialized : str, optional
        ``f.serialize()``, where the caller has it.

    Returns
    -------
    FastCall
    """
    return FastCall(f, what, serialized)


def packed(f: ca.Function, name: str | None = None) -> tuple[ca.Function, tuple[slice, ...]]:
    """``f`` with its inputs stacked into one column vector and its outputs into another, so
    that a call copies one buffer each way.

    Parameters
    ----------
    f : casadi.Function
        An SX Function of dense column-vector inputs and outputs.
    name : str, optional
        Name of the packed Function (default: ``f``'s name + ``_packed``).

    Returns
    -------
    (casadi.Function, tuple of slice)
        The packed Function ``z -> y`` (``z``: the inputs of ``f`` one after the other, ``y``:
        its outputs one after the other, each densified) and where each output of ``f`` lies in
        ``y``.
    """
    args = f.sx_in()
    for a, n in zip(args, f.name_in(), strict=True):
        if a.size2() != 1:
            raise ValueError(f"{f.name()}: input {n} is not a column vector")
    z = ca.SX.sym("z", sum(a.numel() for a in args))
    parts, k = [], 0
    for a in args:
        parts.append(z[k:k + a.numel()])
        k += a.numel()
    outs = [ca.densify(o) for o in f.call(parts)]
    slices, k = [], 0
    for o in outs:
        if o.size2() != 1:
            raise ValueError(f"{f.name()}: an output is not a column vector")
        slices.append(slice(k, k + o.numel()))
        k += o.numel()
    return (ca.Function(name or f"{f.name()}_packed", [z], [ca.vertcat(*outs)], {"cse": True}),
            tuple(slices))


class PackedCall:
    """A casadi Function evaluated on one packed input vector (:func:`packed`): its compiled
    C where a C compiler exists (compiled at the first call), else casadi's virtual machine of
    the same Function (warned once). For the small pieces a physics step runs several times
    (rate loop, actuation, drag): one list copied in, one buffer out.

    Parameters
    ----------
    f : casadi.Function
        The piece (dense column-vector inputs and outputs).
    what : str
        What it is, for the warning where it cannot be compiled.
    compile : bool
        False: always casadi's virtual machine (e.g. a plant told not to compile).
    """

    def __init__(self, f: ca.Function, what: str, compile: bool = True) -> None:
        self.function, self.slices = packed(f)
        self._what = what
        self._cf: CompiledFunction | None = None
        self._fallback = not compile

    def __call__(self, z: Sequence[float] | np.ndarray) -> np.ndarray:
        """The packed outputs for the packed inputs ``z``.

        Parameters
        ----------
        z : sequence of float, shape (n_in,)
            The inputs of the piece one after the other.

        Returns
        -------
        numpy.ndarray, shape (n_out,)
            Its outputs one after the other (:attr:`slices`); where compiled, the output buffer
            itself, overwritten by the next call: copy what you keep.
        """
        cf = self._cf
        if cf is None:
            if not self._fallback:
                cf = self._cf = try_compile(self.function, self._what)
                self._fallback = cf is None
            if cf is None:
                return np.array(self.function(np.asarray(z, dtype=float)),
                                dtype=float).ravel()
        cf.inputs[0][:] = z
        cf.call()
        return cf.outputs[0]


def try_compile(f: ca.Function, what: str,
                serialized: str | None = None) -> CompiledFunction | None:
    """:class:`CompiledFunction` of ``f``, or None with a logged warning where it cannot be
    compiled (the caller then uses casadi's virtual machine).

    Parameters
    ----------
    f : casadi.Function
        The Function.
    what : str
        What it is, for the warning.
    serialized : str, optional
        ``f.serialize()``, where the caller has it.

    Returns
    -------
    CompiledFunction or None
    """
    try:
        return CompiledFunction(f, serialized=serialized)
    except CompilerUnavailable as exc:
        log.warning("%s: not compiled, falling back to casadi's virtual machine (slower): %s",
                    what, exc)
        return None
