"""Moving a batch of many small tensors to an accelerator in one copy."""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

__all__ = ["to_device"]

_ALIGN = 16  # bytes: every tensor starts aligned for any dtype's view


def _leaves(tree: Any, path: tuple = ()):
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from _leaves(v, (*path, k))
    else:
        yield path, tree


def _put(tree: dict, path: tuple, value: Any) -> None:
    for k in path[:-1]:
        tree = tree.setdefault(k, {})
    tree[path[-1]] = value


def to_device(batch: dict, device: torch.device | str) -> dict:
    """``batch`` (nested dicts of CPU tensors) on ``device`` with a single host-to-device copy.

    A replay batch is ~20 tensors of a few KB each; copied one by one, the fixed cost of each
    copy dominates on a GPU. Here all are packed into one pinned byte buffer (each aligned to
    16 bytes), copied once (asynchronously where the buffer is pinned) and viewed back as
    tensors of their own dtypes and shapes on the device. Non-tensor leaves are kept as they are.
    """
    device = torch.device(device)
    leaves = list(_leaves(batch))
    tensors = [(p, t) for p, t in leaves if isinstance(t, Tensor)]
    sizes = [t.numel() * t.element_size() for _, t in tensors]
    offsets, total = [], 0
    for n in sizes:
        offsets.append(total)
        total += -(-n // _ALIGN) * _ALIGN
    pin = device.type == "cuda" and torch.cuda.is_available()
    host = torch.empty(total, dtype=torch.uint8, pin_memory=pin)
    for (_, t), off, n in zip(tensors, offsets, sizes):
        if n:
            host[off:off + n].copy_(t.detach().contiguous().reshape(-1).view(torch.uint8))
    moved = host.to(device, non_blocking=pin)
    out: dict = {}
    for (path, t), off, n in zip(tensors, offsets, sizes):
        _put(out, path, moved[off:off + n].view(t.dtype).view(t.shape))
    for path, v in leaves:
        if not isinstance(v, Tensor):
            _put(out, path, v)
    return out
