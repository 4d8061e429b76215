import ctypes
import subprocess
import sys

import pytest

PROBE = """
import ctypes, sys
import numpy as np
from scenarios.memory_allocator import keep_freed_blocks

class Info(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks",
                                               "fsmblks", "uordblks", "fordblks", "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
if sys.argv[1] == "tuned":
    assert keep_freed_blocks() and keep_freed_blocks()  # idempotent
before = libc.mallinfo2().hblkhd
block = np.ones(1 << 20)  # 8 MB, the size of one (64, 128, 256) float32 tensor
print(libc.mallinfo2().hblkhd - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc only")
def test_a_tuned_process_takes_large_blocks_from_the_heap_not_from_fresh_mmaps():
    try:
        ctypes.CDLL("libc.so.6").mallinfo2
    except (OSError, AttributeError):
        pytest.skip("no glibc >= 2.33")
    mapped = {mode: int(subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True,
                                       check=True).stdout) for mode in ("plain", "tuned")}
    assert mapped["plain"] >= 8 << 20  # glibc's default: a fresh mapping, page-faulted in at every use
    assert mapped["tuned"] == 0
