"""A minibatch's gradient computed on several CPU cores, with the same bits however busy the machine is.

    shards = ShardedGradients(model, shards=2)
    extras = shards.backward(loss_fn, parts)   # model's .grad = sum_k (n_k / n) grad L_k
    shards.close()

The minibatch is cut into ``parts`` (index tensors, ``n_k`` samples each, ``n = sum n_k``);
``loss_fn(module, part)`` returns ``(L_k, extra)``, the mean loss over part ``k``'s samples computed by
``module``. Part 0 runs on ``model`` in the calling thread, part ``k`` on a replica (the model's current
weights, copied in) in worker thread ``k``. Each thread runs torch with ``threads`` intra-op threads (1
by default), and the gradients are combined in part order as ``sum_k (n_k / n) g_k``, which is the
gradient of the whole minibatch's mean loss.

Why not torch's own intra-op threads. Measured on this project's 2-core machine (a PPO-Belief minibatch
of 128 images, forward + backward): 2 intra-op threads are about 1.5x faster than 1 when the machine is
quiet, but 2 to 2.6x *slower* when another process shares the cores (OpenMP's threads spin-wait at
every barrier), and the update's bits depend on the thread count. Two shards of one thread each were
about 1.9x faster than 1 thread when quiet and as fast as 1 thread when busy (each thread only waits for
the other at the end of the minibatch), and their result depends on the number of shards only: the
same seed and shard count give the same bits on a quiet or a loaded machine.
"""

from __future__ import annotations

import copy
import weakref
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import torch
import torch.nn as nn


class ShardedGradients:
    """``model``'s minibatch gradient over ``shards`` threads (see the module docstring)."""

    def __init__(self, model: nn.Module, shards: int, threads: int = 1):
        if isinstance(shards, bool) or not isinstance(shards, int) or shards < 1:
            raise ValueError(f"shards: expected an integer >= 1, got {shards!r}")
        self.model, self.shards, self.threads = model, shards, int(threads)
        self._replicas = [copy.deepcopy(model) for _ in range(shards - 1)]
        self._pool = None
        if shards > 1:
            self._pool = ThreadPoolExecutor(
                shards - 1, thread_name_prefix="update-shard", initializer=torch.set_num_threads,
                initargs=(self.threads,),
            )  # fmt: skip
            # a run that raises before close() must not leave idle threads behind for the interpreter's life
            weakref.finalize(self, self._pool.shutdown, wait=False)

    def split(self, n: int) -> list[slice]:
        """Contiguous, near-equal slices of ``range(n)``, at most one per shard and none empty."""
        k = max(1, min(self.shards, n))
        bounds = [round(i * n / k) for i in range(k + 1)]
        return [slice(bounds[i], bounds[i + 1]) for i in range(k)]

    def backward(self, loss_fn: Callable[[nn.Module, Any], tuple[torch.Tensor, Any]], parts: Sequence,
                 sizes: Sequence[int]) -> list[Any]:  # fmt: skip
        """Set ``model``'s ``.grad`` to ``sum_k (sizes[k] / sum(sizes)) grad loss_fn(., parts[k])[0]``;
        returns the parts' extras, in order. One part: exactly ``loss.backward()`` on ``model``."""
        if not 1 <= len(parts) <= self.shards or len(sizes) != len(parts):
            raise ValueError(f"backward: expected 1..{self.shards} parts with one size each, got {len(parts)}")
        params = list(self.model.parameters())
        for p in params:
            p.grad = None
        if len(parts) == 1:
            loss, extra = loss_fn(self.model, parts[0])
            loss.backward()
            return [extra]
        replicas = self._replicas[: len(parts) - 1]
        with torch.no_grad():
            for replica in replicas:
                for q, p in zip(replica.parameters(), params, strict=True):
                    q.copy_(p)
                    q.grad = None
        futures = [
            self._pool.submit(self._run, loss_fn, replica, part)
            for replica, part in zip(replicas, parts[1:], strict=True)
        ]
        try:
            extras = [self._run(loss_fn, self.model, parts[0])]
        finally:
            extras += [f.result() for f in futures]  # wait for every worker, even if part 0 failed
        total = float(sum(sizes))
        replica_params = [list(r.parameters()) for r in replicas]
        with torch.no_grad():
            for i, p in enumerate(params):
                grads = [p.grad] + [rp[i].grad for rp in replica_params]
                combined = None
                for g, size in zip(grads, sizes, strict=True):
                    if g is None:
                        continue
                    term = g * (size / total)
                    combined = term if combined is None else combined.add_(term)
                p.grad = combined
        return extras

    @staticmethod
    def _run(loss_fn, module: nn.Module, part):
        loss, extra = loss_fn(module, part)
        loss.backward()
        return extra

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
