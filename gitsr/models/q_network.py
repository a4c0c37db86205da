"""The multi-agent Q-network: branches, a fusion, and a Q head shared by every CAV."""

from __future__ import annotations

from typing import Any, cast

import torch
from torch import Tensor, nn

__all__ = ["QNetwork", "ConcatFusion"]


def check_branches(branches: list[nn.Module], owner: str) -> None:
    """At least one branch, each with ``out_dim`` and ``obs_keys``: else an error naming ``owner``."""
    if not branches:
        raise ValueError(f"{owner} needs at least one branch")
    for b in branches:
        if not hasattr(b, "out_dim") or not hasattr(b, "obs_keys"):
            raise ValueError(f"{type(b).__name__} is not a branch: it needs out_dim and obs_keys")


class ConcatFusion(nn.Module):
    """Concatenates the branches' per-CAV embeddings (GITSR eq. 10: Concat(X_L, H_l)).

    Shapes:
        - **input:** a list of ``(B, C, D_k)``
        - **output:** ``(B, C, sum_k D_k)``
    """

    def out_dim(self, in_dims: list[int]) -> int:
        return sum(in_dims)

    def forward(self, embeddings: list[Tensor]) -> Tensor:
        return embeddings[0] if len(embeddings) == 1 else torch.cat(embeddings, dim=-1)


class QNetwork(nn.Module):
    r"""One network giving Q-values for every CAV (MADQN, GITSR eq. 10).

    ``Q = head(fusion([branch(obs) for branch in branches]))``, the head an MLP applied to
    each CAV's fused embedding with shared weights, so the network works for any number
    of CAVs. GITSR is ``[GridBranch(SceneTransformer), GraphBranch(GraphEncoder)]``; the
    paper's baselines use other branch lists (see ``recipes/``).

    Args:
        branches: modules ``obs -> (B, C, out_dim)`` with ``out_dim`` and ``obs_keys``
            (:mod:`gitsr.models.branches`).
        head_hidden: hidden widths of the Q head (default ``(256,)``).
        n_actions: actions per CAV (default ``9``).
        fusion: combines the branch embeddings (default :class:`ConcatFusion`).
        head: the Q head, replacing the MLP of ``head_hidden`` (e.g. a
            :class:`~gitsr.models.DuelingHead`; default ``None``: the MLP).

    Shapes:
        - **input:** the observation dictionary, batched: at least the keys in ``obs_keys``
        - **output:** ``(B, C, n_actions)``; rows of absent CAVs (``obs["agent_mask"] == 0``)
          are meaningless
    """

    def __init__(self, branches: list[nn.Module], head_hidden: tuple[int, ...] | list[int] = (256,),
                 n_actions: int = 9, fusion: nn.Module | None = None, head: nn.Module | None = None) -> None:
        super().__init__()
        check_branches(branches, "QNetwork")
        self.branches = nn.ModuleList(branches)
        self.fusion = fusion if fusion is not None else ConcatFusion()
        self.n_actions = n_actions
        if head is None:
            width = self.fusion.out_dim([b.out_dim for b in branches])  # type: ignore[operator]
            layers: list[nn.Module] = []
            for a, h in zip([width, *head_hidden], head_hidden):
                layers += [nn.Linear(a, h), nn.ReLU()]
            layers.append(nn.Linear(head_hidden[-1] if head_hidden else width, n_actions))
            head = nn.Sequential(*layers)
        elif (head_actions := getattr(head, "n_actions", n_actions)) != n_actions:
            raise ValueError(f"the head gives {head_actions} actions, the QNetwork {n_actions}")
        self.head = head
        keys = {"agent_mask"}
        for branch in branches:
            keys.update(cast(Any, branch).obs_keys)  # checked above: every branch has obs_keys
        self.obs_keys = tuple(sorted(keys))

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        missing = [k for k in self.obs_keys if k not in obs]
        if missing:
            raise KeyError(f"QNetwork needs observation keys {missing}")
        return self.head(self.fusion([b(obs) for b in self.branches]))
