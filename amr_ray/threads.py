"""One thread per process: a trial gets one CPU (`{"cpu": 1}`), and `bench` measures one core."""

from __future__ import annotations

import sys


def single_thread() -> None:
    """Keep BLAS (and torch, if something imported it) on one thread."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(1)
    torch = sys.modules.get("torch")  # the learner does not need torch: never import it here
    if torch is not None:
        torch.set_num_threads(1)
