"""What the benchmarks share (imported as a sibling module: run them as ``python benchmarks/<name>.py``)."""

from __future__ import annotations

import statistics
import time

import torch


def time_updates(module, batches: list[dict], skip: int = 10) -> float:
    """Median seconds of one bare DQN update of ``module`` (a MADQN): TD loss, backward,
    gradient clipping at 10 and an optimizer step, without Lightning; the first ``skip`` are warm-up."""
    opt = module.configure_optimizers()
    times = []
    for b in batches:
        t0 = time.perf_counter()
        loss = module.td_loss(b)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(module.q_network.parameters(), 10.0)
        opt.step()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[skip:])
