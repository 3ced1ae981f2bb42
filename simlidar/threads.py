"""Scoped torch thread counts: a block runs with n intra-op threads, and the caller's count comes back.

The generator, the capture and the env pose a handful of bodies at a time, where torch's own threads
only spin against the ray caster's; and torch's reductions round differently with another thread
count, so a sequence made in a worker process (one thread) must be made with one thread everywhere
for the output not to depend on how generation was split.
"""
from __future__ import annotations

__all__ = ["torch_threads"]


class torch_threads:
    """``with torch_threads(n):`` torch limited to n intra-op threads inside, restored after
    (n None: left as it is)."""

    def __init__(self, n: int | None):
        self.n, self.before = n, None

    def __enter__(self):
        if self.n is not None:
            import torch
            self.before = torch.get_num_threads()
            if self.before != self.n:
                torch.set_num_threads(self.n)
        return self

    def __exit__(self, *exc):
        if self.n is not None and self.before != self.n:
            import torch
            torch.set_num_threads(self.before)
        return False
