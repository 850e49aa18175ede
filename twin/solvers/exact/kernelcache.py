"""Keeping numba's on-disk cache of the compiled kernel in step with the code compiled into it.

numba keys a cached function on its own source file only. The kernel's loop compiles another
module's functions into itself (the peak search of :mod:`twin.solvers.exact.peaks`): without a
check, a changed peaks.py would still run the old compiled code from the cache.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def refresh_stale_cache(functions: Sequence[Any], dependency: Path, marker_name: str) -> None:
    """Flush the on-disk cache of the numba ``functions`` when ``dependency`` changed.

    The digest of ``dependency`` is kept beside numba's index as ``marker_name``; any failure
    leaves the cache as it is (numba internals that moved, a read-only cache directory)."""
    try:  # the cache attributes are numba internals (0.68): checked, never required
        caches = [f._cache for f in functions]
        marker = Path(caches[0].cache_path) / marker_name
        digest = hashlib.blake2b(dependency.read_bytes(), digest_size=16).hexdigest()
        if marker.is_file() and marker.read_text() == digest:
            return
        for c in caches:
            c.flush()
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.write_text(digest)
    except (AttributeError, OSError):
        return
