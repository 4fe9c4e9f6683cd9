"""Where the geometry kernel keeps what it builds once per machine (a light module: no numpy,
no numba, so the compiled kernels' cache can be placed before numba is imported)."""

from __future__ import annotations

import os
from pathlib import Path


def default_cache_dir() -> Path:
    """``$ACTSENSE_CACHE_DIR`` or ``~/.cache/actsense``: meshes' structures, the kernels' machine
    code (``numba/``) and the marker that they were compiled."""
    env = os.environ.get("ACTSENSE_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "actsense"


def numba_cache_dir() -> Path:
    """``$NUMBA_CACHE_DIR`` when set, else ``default_cache_dir() / "numba"``."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else default_cache_dir() / "numba"
