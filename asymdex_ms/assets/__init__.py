"""Asset pipeline: third-party files from pinned PyPI wheels and the assets generated from them, in one cache."""

import os
from pathlib import Path


def cache_dir() -> Path:
    """The asset cache: `$ASYMDEX_MS_CACHE` if set, else `~/.cache/asymdex_ms` (created on demand)."""
    path = Path(os.environ.get("ASYMDEX_MS_CACHE") or Path.home() / ".cache" / "asymdex_ms")
    path.mkdir(parents=True, exist_ok=True)
    return path
