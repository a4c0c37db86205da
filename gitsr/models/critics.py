"""Value networks of actor-critic learners: a value per CAV, from its own inputs or from the whole scene."""

from __future__ import annotations

from typing import Any, cast

import torch
from torch import Tensor, nn

from gitsr.models.mixers import masked_mean_max, scene_summary
from gitsr.models.q_network import check_branches

__all__ = ["SceneCritic"]


class SceneCritic(nn.Module):
    r"""A centralised critic (MAPPO, Yu et al., 2022): each CAV's value from its own embedding and the scene's.

    :math:`V_i(s) = \mathrm{MLP}([h_i, \mathrm{mean}_j m_j h_j, \max_j m_j h_j, \mathrm{summary}(s)])`, with
    :math:`h_i` CAV ``i``'s concatenated branch embeddings (the branches of a :class:`gitsr.models.QNetwork`),
    the mean and max over the present CAVs (:math:`m_j`), and :func:`gitsr.models.mixers.scene_summary` (the
    mean and max of every present vehicle's features, HDVs included). Agent-specific and global at once, for
    any number of CAVs; the decentralised critic of IPPO is a :class:`~gitsr.models.QNetwork` with one output.

    Args:
        branches: modules ``obs -> (B, C, out_dim)`` with ``out_dim`` and ``obs_keys``.
        head_hidden: hidden widths of the value MLP (default ``(256,)``; its first layer is lazy).

    Shapes:
        - **input:** the observation dictionary, batched: at least the keys in ``obs_keys``
        - **output:** ``(B, C, 1)``; rows of absent CAVs are meaningless
    """

    def __init__(self, branches: list[nn.Module], head_hidden: tuple[int, ...] | list[int] = (256,)) -> None:
        super().__init__()
        check_branches(branches, "SceneCritic")
        self.branches = nn.ModuleList(branches)
        layers: list[nn.Module] = []
        for k, h in enumerate(head_hidden):
            layers += [nn.LazyLinear(h) if k == 0 else nn.Linear(head_hidden[k - 1], h), nn.ReLU()]
        layers.append(nn.Linear(head_hidden[-1], 1) if head_hidden else nn.LazyLinear(1))
        self.head = nn.Sequential(*layers)
        keys = {"agent_mask", "features", "vehicle_mask"}
        for branch in branches:
            keys.update(cast(Any, branch).obs_keys)
        self.obs_keys = tuple(sorted(keys))
        self.n_actions = 1

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        h = torch.cat([b(obs) for b in self.branches], dim=-1)  # (B, C, D)
        mean, top = (t.unsqueeze(1) for t in masked_mean_max(h, obs["agent_mask"]))
        scene = scene_summary(obs).to(h.dtype).unsqueeze(1)
        n = h.shape[1]
        return self.head(torch.cat([h, mean.expand(-1, n, -1), top.expand(-1, n, -1), scene.expand(-1, n, -1)],
                                   dim=-1))
