"""The recorder's heap policy (`bound_heap`): large buffers stay mmapped, so freeing them gives
the memory back, however large a buffer was freed before (glibc otherwise raises its mmap
threshold to that size, and later buffers come from the heap, where they fragment it)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from zenform.logs import recorder

# In a fresh interpreter: free one 4 MiB buffer (glibc's dynamic threshold rises past 1 MiB),
# then allocate 1 MiB: is it an mmapped block (mallinfo2's hblks counts them)?
PROBE = """
import ctypes, sys
from zenform.logs.recorder import bound_heap
class MI(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MI
if sys.argv[1] == "bound":
    assert bound_heap()
big = bytearray(4 << 20)
del big
before = libc.mallinfo2().hblks
buf = bytearray(1 << 20)
print(libc.mallinfo2().hblks - before)
"""


def _glibc_mallinfo2() -> bool:
    lib = recorder._libc()
    return lib is not None and hasattr(lib, "mallinfo2") and hasattr(lib, "mallopt")


@pytest.mark.skipif(not _glibc_mallinfo2(), reason="glibc 2.33+ only (mallopt, mallinfo2)")
@pytest.mark.parametrize("policy, mmapped", [("bound", "1"), ("default", "0")])
def test_large_buffers_stay_mmapped_after_a_larger_one_was_freed(policy, mmapped):
    out = subprocess.run([sys.executable, "-c", PROBE, policy], capture_output=True, text=True, timeout=60,
                         check=True)
    assert out.stdout.strip() == mmapped, out.stderr

