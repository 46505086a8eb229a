"""One log line per LM iteration and the cost curves for TensorBoard."""

from __future__ import annotations

import logging
import time
from typing import TYPE_CHECKING

from torch import Tensor

if TYPE_CHECKING:
    from torchcalli.optimize.problems import Problems

__all__ = ["Progress"]

log = logging.getLogger("torchcalli")


class Progress:
    """One log line per LM iteration and cost curves for TensorBoard."""

    def __init__(self, label: str, prob: Problems, writer=None, every: int = 1, tag: str = "cost"):
        self.label, self.prob, self.writer, self.every = label, prob, writer, every
        self.tag = tag
        self.t0 = time.perf_counter()

    def __call__(self, it: int, x: Tensor, cost: Tensor, running: Tensor) -> None:
        if self.writer is not None:
            for b in range(len(cost)):
                stroke, order = int(self.prob.stroke[b]) + 1, int(self.prob.order[b])
                tag = f"{self.tag}/stroke{stroke:02d}/order{order}"
                self.writer.add_scalar(tag, float(cost[b]), it)
        if it % self.every == 0:
            log.info(
                "%s iter %3d: %d/%d problems running, total cost %.2f, %.1f s",
                self.label,
                it,
                int(running.sum()),
                len(running),
                float(cost.sum()),
                time.perf_counter() - self.t0,
            )
