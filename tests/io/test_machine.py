"""Freed arrays go back to the system (io.machine.return_freed_memory)."""

from __future__ import annotations

import subprocess
import sys

PROBE = """
import sys, numpy as np
from kinect_eval.io.machine import return_freed_memory
def rss():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS"):
            return int(line.split()[1]) / 1024
if sys.argv[1] == "set":
    assert return_freed_memory()
base = rss()
first = np.ones(1_000_000); del first      # an 8 MB array freed: glibc raises its threshold
keep = [np.ones(1_000_000) for _ in range(20)]
last = keep[-1]; del keep                  # 19 of 20 arrays freed, the last one kept
print(round(rss() - base))
"""


def _growth_mb(mode: str) -> int:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True,
                         check=True)
    return int(out.stdout.strip())


def test_freed_large_arrays_leave_the_resident_memory() -> None:
    # with the threshold fixed only the kept 8 MB array stays resident; glibc's default keeps
    # the freed ones in its heap (measured here: 8 MB against 153 MB)
    assert _growth_mb("set") < 40
    assert _growth_mb("default") > 80


CHILD_PEAK = """
import resource
from kinect_eval.io.machine import own_peak_rss_mb
print(own_peak_rss_mb(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def test_own_peak_is_not_the_parents_resident_size() -> None:
    """A process started by a large one: Linux's ru_maxrss carries the parent's resident size
    over the exec (the first value shows the setup catches that); own_peak_rss_mb must not."""
    import numpy as np

    held = np.ones(400 * 2**20 // 8)  # 400 MB resident in this process while the child runs
    out = subprocess.run([sys.executable, "-c", CHILD_PEAK], capture_output=True, text=True,
                         check=True)
    del held
    own, ru_maxrss = (float(v) for v in out.stdout.split())
    assert ru_maxrss > 390  # the inherited figure (if Linux stops doing this, own still holds)
    assert 5 < own < 200  # the child: an interpreter and numpy, nowhere near 400 MB
