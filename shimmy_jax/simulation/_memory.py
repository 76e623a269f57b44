"""How much memory a request may take: the limit eager checks measure their estimates against."""

from __future__ import annotations

import os

__all__ = ["memory_limit_bytes"]


def memory_limit_bytes() -> int:
    """Half of this machine's physical memory (8 GiB where it cannot be read)."""
    try:
        return int(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")) // 2
    except (ValueError, OSError, AttributeError):
        return 8 * 2**30
