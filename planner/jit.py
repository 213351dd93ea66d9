"""numba for the planner's kernels, with its on-disk cache keyed on their sources.

The one place the planner imports numba: a kernel module takes `njit` from here, so the
cache folder is keyed before the first kernel is decorated, and importing the rest of the
planner (scenario, geo, the lab) neither touches os.environ nor reads any file.

numba invalidates a cached kernel when its own file changes, not when a kernel it calls (in
another file) does, and would then run stale machine code. Keying the folder on a hash of
the compiled sources (every planner module that imports numba or this module, and
importance.py, whose parameter-layout constants the kernels freeze) makes any edit to them
start from a clean cache; edits elsewhere keep it. NUMBA_CACHE_DIR, when set, is the parent
folder; a child process inherits the keyed folder as it is.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

_COMPILED = re.compile(r"^\s*(?:(?:from|import) numba\b|from planner\.jit import njit\b)",
                       re.MULTILINE)
_FROZEN_CONSTANTS = ("importance.py", "phi_layout.py")
_DEFAULT_BASE = Path.home() / ".cache" / "hazmat-gcs" / "numba"


def sources_key(folder: Path = Path(__file__).parent) -> str:
    """12 hex digits of the sources numba compiles (the lab, a subpackage, is not among them)."""
    digest = hashlib.sha1()
    for path in sorted(folder.glob("*.py")):
        text = path.read_bytes()
        if path.name in _FROZEN_CONSTANTS or _COMPILED.search(text.decode("utf-8", "replace")):
            digest.update(path.name.encode())
            digest.update(text)
    return digest.hexdigest()[:12]


def key_cache_dir() -> Path:
    """Point NUMBA_CACHE_DIR at <base>/<sources_key()> and return it."""
    key = sources_key()
    base = Path(os.environ.get("NUMBA_CACHE_DIR") or _DEFAULT_BASE)
    if base.name != key:
        os.environ["NUMBA_CACHE_DIR"] = str(base / key)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba already imported: it read the variable at import
        config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]
    return Path(os.environ["NUMBA_CACHE_DIR"])


CACHE_DIR = key_cache_dir()

from numba import njit, prange  # noqa: E402  (after the cache folder is keyed)
from numba.core import event as _numba_event  # noqa: E402

COMPILING_NOTICE = (f"planner: compiling the numba kernels (once per change of the planner's "
                    f"kernels, about a minute; cache {CACHE_DIR})")


class _FirstCompile(_numba_event.Listener):
    """Calls `notify` once, when numba starts compiling a kernel it found in no cache."""

    def __init__(self, notify: Callable[[], None]) -> None:
        self._notify: Callable[[], None] | None = notify

    def on_start(self, event: _numba_event.Event) -> None:
        notify, self._notify = self._notify, None
        if notify is not None:
            notify()

    def on_end(self, event: _numba_event.Event) -> None:
        pass


@contextlib.contextmanager
def notify_first_compile(notify: Callable[[], None]) -> Iterator[None]:
    """Within the block, call `notify()` when the first kernel compiles (a cache hit is no
    compile: numba raises "numba:compile" only after its cache had no machine code)."""
    listener = _FirstCompile(notify)
    _numba_event.register("numba:compile", listener)
    try:
        yield
    finally:
        _numba_event.unregister("numba:compile", listener)


__all__ = ["CACHE_DIR", "COMPILING_NOTICE", "njit", "notify_first_compile", "prange",
           "sources_key"]
