"""Scoped torch thread counts: a block runs with n intra-op threads, and the caller's count comes back.

The generator, the capture and the env pose a handful of bodies at a time, where torch's own threads
only spin against the ray caster's; and torch's reductions round differently with another thread
count, so a sequence made in a worker process (one thread) must be made with one thread everywhere
for the output not to depend on how generation was split.

Torch is optional here: when no one has imported it, nothing in the block can run on its threads
(the body's numpy route needs none), so the block leaves it unimported rather than pay 1.3 s to
set a count no one reads.
"""
from __future__ import annotations

import sys

__all__ = ["torch_threads"]


class torch_threads:
    """``with torch_threads(n):`` torch limited to n intra-op threads inside, restored after
    (n None, or torch not imported: left as it is)."""

    def __init__(self, n: int | None):
        self.n, self.before, self.torch = n, None, None

    def __enter__(self):
        self.torch = sys.modules.get("torch") if self.n is not None else None
        if self.torch is not None:
            self.before = self.torch.get_num_threads()
            if self.before != self.n:
                self.torch.set_num_threads(self.n)
        return self

    def __exit__(self, *exc):
        if self.torch is not None and self.before != self.n:
            self.torch.set_num_threads(self.before)
        return False
