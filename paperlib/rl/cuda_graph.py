"""A training step (losses, backward, optimiser steps) captured once as a CUDA graph, then replayed."""

from __future__ import annotations

from collections.abc import Callable

import torch

Batch = dict[str, torch.Tensor]


class GraphedStep:
    """Runs `step(batch) -> metrics` as one CUDA graph replay instead of hundreds of kernel launches.

    The first `warmup` calls run eagerly (real steps on real batches, on a side stream as CUDA
    graphs ask), the next one captures the step on static copies of its inputs, and every call from
    then on copies the batch into those inputs and replays the graph. Capturing does not run the
    step, so the capturing call replays it once: no update is skipped or repeated.

    What the step must allow (as DDPGAgent.update does, with `capturable` optimisers): only device
    work, no host synchronisation, tensors of the same shapes at every call, and optimiser state
    that is not replaced after the capture (rebuilding an optimiser needs a new GraphedStep).
    """

    def __init__(self, step: Callable[[Batch], Batch], warmup: int = 3):
        self.step, self.warmup, self.calls = step, warmup, 0
        self.graph: torch.cuda.CUDAGraph | None = None
        self.static_batch: Batch | None = None
        self.static_metrics: Batch | None = None

    def __call__(self, batch: Batch) -> Batch:
        self.calls += 1
        if self.calls <= self.warmup:
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                metrics = self.step(batch)
            torch.cuda.current_stream().wait_stream(side)
            return metrics
        if self.graph is None:
            self.static_batch = {k: v.clone() for k, v in batch.items()}
            self.graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(self.graph):
                self.static_metrics = self.step(self.static_batch)
        for k, v in batch.items():
            self.static_batch[k].copy_(v, non_blocking=True)
        self.graph.replay()
        # the next replay overwrites the static outputs; the caller keeps this step's own
        return {k: v.clone() for k, v in self.static_metrics.items()}
