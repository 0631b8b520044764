"""A disk that fills up, for the disk-full rows (tests/test_hardening*.py).

As root (a developer's container, CI) a tmpfs of a few hundred kilobytes is mounted for the
test: writes past its size fail with ENOSPC, as on a full SD card. Elsewhere the process that
writes gets a file-size limit (RLIMIT_FSIZE; Python ignores SIGXFSZ, so writes past it fail
with EFBIG): the same failing ``write()`` for the code under test.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

#: runs argv[1:] with RLIMIT_FSIZE = argv[1] bytes
_RLIMIT_EXEC = ("import os, resource, sys; n = int(sys.argv[1]); "
                "resource.setrlimit(resource.RLIMIT_FSIZE, (n, n)); "
                "os.execv(sys.argv[2], sys.argv[2:])")


@dataclass(frozen=True)
class SmallDisk:
    """``path``: a directory whose files can hold about ``size_bytes``; ``prefix``: put it
    before the argv of the process that writes there (empty on a tmpfs); ``how``: which."""

    path: Path
    size_bytes: int
    prefix: tuple[str, ...]
    how: str

    def argv(self, argv: list[str]) -> list[str]:
        if not self.prefix:
            return argv
        exe = argv[0] if os.path.isabs(argv[0]) else (shutil.which(argv[0]) or argv[0])
        return [*self.prefix, exe, *argv[1:]]


@contextlib.contextmanager
def small_disk(tmp_path: Path, size_bytes: int) -> Iterator[SmallDisk]:
    """A directory that is full after ``size_bytes`` (see the module's docstring)."""
    d = tmp_path / "small-disk"
    d.mkdir()
    mounted = False
    if os.geteuid() == 0 and shutil.which("mount"):
        p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_bytes}", "tmpfs", str(d)],
                           capture_output=True, text=True, timeout=30)
        mounted = p.returncode == 0
    try:
        if mounted:
            yield SmallDisk(d, size_bytes, (), f"tmpfs of {size_bytes} bytes (ENOSPC)")
        else:
            yield SmallDisk(d, size_bytes, (sys.executable, "-c", _RLIMIT_EXEC, str(size_bytes)),
                            f"RLIMIT_FSIZE {size_bytes} bytes (EFBIG)")
    finally:
        if mounted:
            subprocess.run(["umount", "-l", str(d)], capture_output=True, timeout=30)
