"""Two-layer Voronoi coverage planning for hybrid aerial-ground teams (pure computation)."""

from __future__ import annotations

import hashlib
import os
import re
import sys
from pathlib import Path

# Sources whose code or constants numba compiles into machine code: files that import
# numba, and importance.py, whose parameter-layout constants the kernels freeze.
_COMPILED = re.compile(r"^\s*(from|import) numba\b", re.MULTILINE)
_FROZEN_CONSTANTS = ("importance.py",)


def _key_numba_cache() -> None:
    """Put numba's on-disk cache in a folder named after the planner's sources.

    numba invalidates a cached kernel when its own file changes, not when a kernel it calls
    (in another file) does, and would then run stale machine code. Keying the folder on a
    hash of the compiled sources makes any edit to them start from a clean cache; edits
    elsewhere keep it. NUMBA_CACHE_DIR, when set, is the parent folder.
    """
    digest = hashlib.sha1()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        text = path.read_bytes()
        if path.name in _FROZEN_CONSTANTS or _COMPILED.search(text.decode("utf-8", "replace")):
            digest.update(path.name.encode())
            digest.update(text)
    key = digest.hexdigest()[:12]
    default = Path.home() / ".cache" / "hazmat-gcs" / "numba"
    base = Path(os.environ.get("NUMBA_CACHE_DIR") or default)
    if base.name != key:  # a child process inherits the keyed folder as it is
        os.environ["NUMBA_CACHE_DIR"] = str(base / key)
    config = sys.modules.get("numba.core.config")
    if config is not None:  # numba already imported: it read the variable at import
        config.CACHE_DIR = os.environ["NUMBA_CACHE_DIR"]


_key_numba_cache()
