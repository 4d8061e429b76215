"""Per-scene seeds derived from one campaign seed, independent of worker count and order."""
from __future__ import annotations

import numpy as np


def scene_seed(seed: int, index: int) -> int:
    """The seed of scene ``index`` of a run with ``seed`` (a 63-bit integer)."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(2, np.uint64)[0] >> np.uint64(1))
