"""The memory available to this process now (for the refusal of a scene that cannot fit, before any work)."""

from __future__ import annotations

import os


def available_memory() -> int | None:
    """Bytes of memory available to this process now: ``MemAvailable`` of /proc/meminfo (else the
    free pages of ``os.sysconf``), capped by a cgroup v2 ``memory.max`` limit; None when unknown."""
    have = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    have = int(line.split()[1]) * 1024
                    break
    except (OSError, ValueError, IndexError):
        pass
    if have is None:
        try:
            have = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (ValueError, OSError, AttributeError):
            return None
    try:
        with open("/sys/fs/cgroup/memory.max") as f:
            limit = f.read().strip()
        with open("/sys/fs/cgroup/memory.current") as f:
            used = int(f.read().strip())
        if limit != "max":
            have = min(have, max(int(limit) - used, 0))
    except (OSError, ValueError):
        pass
    return have
