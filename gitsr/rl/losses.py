"""Losses of the learners: each takes the networks and a sampled batch and returns the loss to minimise and
what the rest of the loop needs from it (a replay sampler's new priorities), and nothing else: the networks,
the target updates and the buffer belong to others (the learner, :mod:`gitsr.rl.targets`, the buffer)."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["LossOutput", "DQNLoss", "QMixLoss", "greedy_values"]


class LossOutput(NamedTuple):
    """``loss``: the scalar to minimise; ``td_errors``: ``(B,)`` each transition's mean ``|TD error|`` over
    its present CAVs (no gradient), what a prioritized sampler takes as new priorities."""

    loss: Tensor
    td_errors: Tensor


class DQNLoss:
    r"""The multi-agent TD loss of MADQN (GITSR paper, "Decision-making with RL").

    For a transition ``(s, a, r, s', terminated)`` and every CAV ``i`` present in ``s``:
    ``y_i = r_i + gamma * (1 - terminated) * alive_i(s') * max_a Q_target(s', a)_i``; with ``double_dqn``
    the online network picks the action and the target network values it; with ``action_masking`` the max
    (and the pick) is over the allowed actions of ``s'`` only. A CAV gone from ``s'`` bootstraps nothing;
    a truncated episode bootstraps as usual. ``r`` is shared ``(B,)`` or per CAV ``(B, C)``; an n-step batch
    carries each transition's ``gamma^m`` as ``discount``, used in place of ``gamma``. The loss is the Huber
    loss between ``Q(s, a_i)_i`` and ``y_i``, weighted by the batch's importance ``weights`` (prioritized
    replay) where it has them, averaged over the present CAVs.

    Args:
        gamma: discount of 1-step batches.
        double_dqn: double DQN targets (default ``False``).
        huber_delta: (default ``1.0``).
        action_masking: the max over the allowed actions (``next_obs["action_mask"]``) only (default ``False``).

    Shapes:
        - **batch:** ``obs``, ``next_obs`` (dicts of ``(B, ...)``), ``action`` ``(B, C)``, ``reward`` ``(B,)`` or
          ``(B, C)``, ``terminated`` ``(B,)``, optionally ``discount`` ``(B,)`` and ``weights`` ``(B,)``.
        - **output:** :class:`LossOutput`: a scalar and ``(B,)``.
    """

    def __init__(self, gamma: float, double_dqn: bool = False, huber_delta: float = 1.0,
                 action_masking: bool = False) -> None:
        self.gamma, self.double_dqn, self.huber_delta, self.action_masking = gamma, double_dqn, huber_delta, action_masking

    def __call__(self, q_network: nn.Module, target_network: nn.Module, batch: dict) -> LossOutput:
        obs, next_obs = batch["obs"], batch["next_obs"]
        q = q_network(obs).gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)  # (B, C)
        with torch.no_grad():
            value = greedy_values(q_network, target_network, next_obs, self.double_dqn, self.action_masking)
            alive = next_obs["agent_mask"].bool() & ~batch["terminated"].bool().unsqueeze(-1)
            # n-step batches carry each transition's gamma^m; 1-step ones use gamma
            discount = batch["discount"].to(q.dtype).unsqueeze(-1) if "discount" in batch else self.gamma
            # where, not a product: a masked-out value (-inf) of a gone CAV must give 0, not nan
            reward = batch["reward"].to(q.dtype)
            reward = reward.unsqueeze(-1) if reward.dim() == 1 else reward  # shared, or one per CAV (B, C)
            target = reward + discount * torch.where(alive, value, 0.0)
        mask = obs["agent_mask"].to(q.dtype)
        loss = F.huber_loss(q, target, reduction="none", delta=self.huber_delta)
        if "weights" in batch:  # prioritized replay: importance-sampling weights per transition
            loss = loss * batch["weights"].to(q.dtype).unsqueeze(-1)
        with torch.no_grad():
            td_errors = ((q - target).abs() * mask).sum(-1) / mask.sum(-1).clamp(min=1.0)
        return LossOutput((loss * mask).sum() / mask.sum().clamp(min=1.0), td_errors)


def greedy_values(q_network: nn.Module, target_network: nn.Module, next_obs: dict, double_dqn: bool,
                  action_masking: bool) -> Tensor:
    """``(B, C)``: each CAV's bootstrap value in ``next_obs``: the target network's max (over the allowed actions
    with ``action_masking``), or with ``double_dqn`` its value of the online network's pick."""
    q_next = target_network(next_obs)
    allowed = next_obs["action_mask"].bool() if action_masking else None
    if double_dqn:
        q_pick = q_network(next_obs)
        if allowed is not None:
            q_pick = q_pick.masked_fill(~allowed, -torch.inf)
        return q_next.gather(-1, q_pick.argmax(-1, keepdim=True)).squeeze(-1)
    return (q_next if allowed is None else q_next.masked_fill(~allowed, -torch.inf)).max(-1).values


class QMixLoss:
    r"""The TD loss of value factorisation (QMIX, and VDN with :class:`gitsr.models.VDNMixer`), on the team
    reward.

    ``Q_tot(s, a) = mixer(Q(s, a_i)_i, s)``; ``y = r + gamma * (1 - terminated) * mixer'(V_i(s'), s')`` with
    ``V_i(s')`` each CAV's greedy value under the target network (:func:`greedy_values`: double DQN and action
    masks as in :class:`DQNLoss`), 0 for a CAV gone from ``s'``, and ``mixer'`` the target mixer. The loss is
    the Huber loss between ``Q_tot`` and ``y`` (times importance ``weights`` where given), averaged over the
    batch; ``td_errors`` are ``|Q_tot - y|``. The reward must be the team's ``(B,)``: a per-CAV reward has no
    place in one team value.

    Args:
        gamma, double_dqn, huber_delta, action_masking: as in :class:`DQNLoss`.

    Shapes:
        - **batch:** as :class:`DQNLoss`'s, ``reward`` ``(B,)``.
        - **output:** :class:`LossOutput`: a scalar and ``(B,)``.
    """

    def __init__(self, gamma: float, double_dqn: bool = False, huber_delta: float = 1.0,
                 action_masking: bool = False) -> None:
        self.gamma, self.double_dqn, self.huber_delta, self.action_masking = gamma, double_dqn, huber_delta, action_masking

    def __call__(self, q_network: nn.Module, target_network: nn.Module, mixer: nn.Module, target_mixer: nn.Module,
                 batch: dict) -> LossOutput:
        obs, next_obs = batch["obs"], batch["next_obs"]
        reward = batch["reward"]
        if reward.dim() != 1:
            raise ValueError("value factorisation learns from the team reward (B,); this batch has one per CAV "
                             f"{tuple(reward.shape)}: set data.per_cav_reward: false")
        q = q_network(obs).gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)  # (B, C)
        q_tot = mixer(q, obs)
        with torch.no_grad():
            value = greedy_values(q_network, target_network, next_obs, self.double_dqn, self.action_masking)
            value = torch.where(next_obs["agent_mask"].bool(), value, 0.0)  # a gone CAV: no value (not -inf)
            discount = batch["discount"].to(q.dtype) if "discount" in batch else self.gamma
            running = (~batch["terminated"].bool()).to(q.dtype)
            target = reward.to(q.dtype) + discount * running * target_mixer(value, next_obs)
        loss = F.huber_loss(q_tot, target, reduction="none", delta=self.huber_delta)
        if "weights" in batch:
            loss = loss * batch["weights"].to(q.dtype)
        return LossOutput(loss.mean(), (q_tot - target).detach().abs())
