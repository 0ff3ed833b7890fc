"""What the machine offers a run: memory (read from /proc and the cgroup, or overridden), and
how freed memory goes back to it."""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import resource
from pathlib import Path

__all__ = ["MEMORY_ENV", "MMAP_THRESHOLD_BYTES", "available_memory_mb", "own_peak_rss_mb",
           "return_freed_memory", "trim_freed_memory"]

#: arrays above this size get their own memory mapping, returned to the system when freed
MMAP_THRESHOLD_BYTES = 1024 * 1024
_M_MMAP_THRESHOLD = -3  # glibc malloc.h


def return_freed_memory() -> bool:
    """Make large arrays freed by a run go back to the system (glibc only; True when set).

    glibc raises its mmap threshold each time a large mapped block is freed (up to 32 MB), so
    after the first few trial-sized arrays every later one comes from the heap, whose high-water
    mark never shrinks: a long recording's transient arrays (the smoother's covariances, a
    variant's intermediates) then stay in the process's resident memory. Fixing the threshold
    (``mallopt(M_MMAP_THRESHOLD)``, as ``MALLOC_MMAP_THRESHOLD_`` would) keeps every array
    above :data:`MMAP_THRESHOLD_BYTES` (1 MiB) in its own mapping. Measured on a 6-camera,
    119 s trial: the fusion stage grew by 72 MB without it, 38 MB with it (docs/run.md). The
    threshold was 128 KiB until the arrays of a short trial (a 30 s trial's are a few hundred
    kB) were seen to be mapped and unmapped over and over: at 1 MiB a seed of
    ``reproduce-paper`` spends 1.2-1.5 s of system time instead of 3.7-4.8 s (1.29 M page
    faults -> 0.36 M), while a long trial's arrays (MBs) still get their own mappings.
    """
    libc = _libc()
    if libc is None:
        return False
    try:
        return bool(libc.mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES))
    except AttributeError:
        return False


def trim_freed_memory() -> bool:
    """Give the heap's free pages back to the system now (glibc ``malloc_trim(0)``; True when
    called). The loaders' and the filter's small objects (a parsed JSON's floats, a CSV's
    cells) are freed into the heap, whose pages otherwise stay resident: measured on a
    6-camera, 119 s trial, 23 MB after validation and about 15 MB after each fusion variant.
    Called by the run between its stages; it changes no result.
    """
    libc = _libc()
    if libc is None:
        return False
    try:
        libc.malloc_trim(0)
    except AttributeError:
        return False
    return True


@functools.lru_cache(maxsize=1)
def _libc() -> ctypes.CDLL | None:
    """The C library, looked up once (``find_library`` may run ``ldconfig``), or None."""
    name = ctypes.util.find_library("c")
    if not name:
        return None
    try:
        return ctypes.CDLL(name)
    except OSError:
        return None


#: environment variable overriding the memory a run may use (MB), e.g. for a shared machine
MEMORY_ENV = "KINECT_EVAL_MEMORY_MB"


def _read(path: str) -> str | None:
    try:
        return Path(path).read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        return None


def _meminfo_mb(key: str) -> float | None:
    text = _read("/proc/meminfo")
    if text is None:
        return None
    for line in text.splitlines():
        if line.startswith(key + ":"):
            parts = line.split()
            try:
                return float(parts[1]) / 1024.0  # kB
            except (IndexError, ValueError):
                return None
    return None


def _cgroup_limit_mb() -> float | None:
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        text = _read(path)
        if text and text != "max":
            try:
                value = float(text) / 2**20
            except ValueError:
                continue
            if value < 2**40:  # "no limit" is written as a huge number in cgroup v1
                return value
    return None


def available_memory_mb() -> float | None:
    """The memory (MB) this machine has for a run: ``$KINECT_EVAL_MEMORY_MB`` when set, else
    the smaller of the physical memory and the cgroup's limit; None when unknown."""
    env = os.environ.get(MEMORY_ENV)
    if env:
        try:
            return float(env)
        except ValueError:
            from kinect_eval.errors import KinectEvalError

            raise KinectEvalError(f"{MEMORY_ENV}={env!r} is not a number of MB") from None
    values = [v for v in (_meminfo_mb("MemTotal"), _cgroup_limit_mb()) if v is not None]
    return min(values) if values else None


def own_peak_rss_mb() -> float:
    """This process's peak resident memory so far (MB): its own pages only, since it started.

    On Linux ``VmHWM`` of ``/proc/self/status`` (the high-water mark of this process's memory
    map). Not ``getrusage(RUSAGE_SELF).ru_maxrss``: Linux carries into it the resident size
    of the process *before* its ``exec``, a copy of the parent (a ``kinect-eval run`` started
    by a process holding 800 MB reported 800 MB, measured). Elsewhere ``ru_maxrss``. Children
    (the run's workers, the C3D writer's forks) are not counted either way.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return float(line.split()[1]) / 1024.0  # kB
    except OSError:  # pragma: no cover - no procfs
        pass
    return float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) / 1024.0  # kB on Linux
