"""Losses of the learners: each takes the networks and a sampled batch and returns the loss to minimise and
what the rest of the loop needs from it (a replay sampler's new priorities), and nothing else: the networks,
the target updates and the buffer belong to others (the learner, :mod:`gitsr.rl.targets`, the buffer)."""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["LossOutput", "DQNLoss", "QMixLoss", "greedy_values", "PPOLoss", "PPOLossOutput", "masked_logits"]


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
    replay) where it has them, averaged over the present CAVs. ``reward_scale`` multiplies ``r`` (an n-step
    batch's discounted sum) in the target: a positive scale leaves the optimal policy unchanged and puts the
    Q-values, and so the TD errors, on that scale, where the Huber loss of ``huber_delta`` is quadratic.

    Args:
        gamma: discount of 1-step batches.
        double_dqn: double DQN targets (default ``False``).
        huber_delta: (default ``1.0``).
        action_masking: the max over the allowed actions (``next_obs["action_mask"]``) only (default ``False``).
        reward_scale: (default ``1.0``, the rewards as they are).

    Shapes:
        - **batch:** ``obs``, ``next_obs`` (dicts of ``(B, ...)``), ``action`` ``(B, C)``, ``reward`` ``(B,)`` or
          ``(B, C)``, ``terminated`` ``(B,)``, optionally ``discount`` ``(B,)`` and ``weights`` ``(B,)``.
        - **output:** :class:`LossOutput`: a scalar and ``(B,)``.
    """

    def __init__(self, gamma: float, double_dqn: bool = False, huber_delta: float = 1.0,
                 action_masking: bool = False, reward_scale: float = 1.0) -> None:
        self.gamma, self.double_dqn, self.huber_delta, self.action_masking = gamma, double_dqn, huber_delta, action_masking
        self.reward_scale = reward_scale

    def __call__(self, q_network: nn.Module, target_network: nn.Module, batch: dict) -> LossOutput:
        obs, next_obs = batch["obs"], batch["next_obs"]
        q = q_network(obs).gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)  # (B, C)
        with torch.no_grad():
            value = greedy_values(q_network, target_network, next_obs, self.double_dqn, self.action_masking)
            alive = next_obs["agent_mask"].bool() & ~batch["terminated"].bool().unsqueeze(-1)
            # n-step batches carry each transition's gamma^m; 1-step ones use gamma
            discount = batch["discount"].to(q.dtype).unsqueeze(-1) if "discount" in batch else self.gamma
            # where, not a product: a masked-out value (-inf) of a gone CAV must give 0, not nan
            reward = batch["reward"].to(q.dtype) * self.reward_scale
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


class PPOLossOutput(NamedTuple):
    """``loss``: the scalar to minimise (policy + ``value_coef`` value - ``entropy_coef`` entropy); the rest,
    without gradient, for logging: each term, the approximate KL between the old and new policy, and the
    fraction of present CAV rows whose ratio was clipped."""

    loss: Tensor
    policy_loss: Tensor
    value_loss: Tensor
    entropy: Tensor
    approx_kl: Tensor
    clip_fraction: Tensor


def masked_logits(logits: Tensor, obs: dict[str, Tensor], action_masking: bool) -> Tensor:
    """``logits`` with the actions ``obs["action_mask"]`` forbids at the dtype's lowest value (their
    probability is exactly 0, never sampled, and nothing is ``nan``); absent CAVs' rows keep every action."""
    if not action_masking:
        return logits
    allowed = obs["action_mask"].bool() | ~obs["agent_mask"].bool().unsqueeze(-1)
    return logits.masked_fill(~allowed, torch.finfo(logits.dtype).min)


def _present_mean(x: Tensor, present: Tensor, count: Tensor) -> Tensor:
    # where, not a product: an absent row may hold anything (an inf ratio), never a nan in the sum
    return torch.where(present.bool(), x, 0.0).sum() / count


class PPOLoss:
    r"""The clipped PPO objective (Schulman et al., 2017) over each present CAV, as MAPPO (Yu et al., 2022)
    uses it: decentralised actor, a critic whose values may read the whole scene.

    For each present CAV row: ``rho = exp(log pi(a|o) - log pi_old(a|o))``, the policy loss
    ``-min(rho A, clip(rho, 1 - clip, 1 + clip) A)`` (``A`` normalised over the batch's present rows with
    ``normalize_advantages``), the value loss ``max((V - R)^2, (V_old + clip(V - V_old, -value_clip,
    value_clip) - R)^2) / 2`` (plain ``(V - R)^2 / 2`` with ``value_clip=None``) and the policy's entropy;
    each a mean over the present rows only: absent CAVs (``obs["agent_mask"] == 0``) contribute to no term.
    With ``action_masking`` the log-probabilities and entropy are those of the policy over the allowed actions.

    Args:
        clip: the ratio's clip range (default ``0.2``).
        value_clip: the value's clip range around the old value (default ``0.2``; ``None``: unclipped).
        value_coef: weight of the value loss (default ``0.5``).
        entropy_coef: weight of the entropy bonus (default ``0.01``).
        normalize_advantages: (default ``True``).
        action_masking: (default ``False``).

    Shapes:
        - **batch:** ``obs`` (a dict of ``(B, ...)``), ``action``, ``log_prob``, ``value``, ``advantage``,
          ``return`` (each ``(B, C)``), optionally ``valid`` ``(B,)`` (rows out of every term where false).
        - **output:** :class:`PPOLossOutput` of scalars.
    """

    def __init__(self, clip: float = 0.2, value_clip: float | None = 0.2, value_coef: float = 0.5,
                 entropy_coef: float = 0.01, normalize_advantages: bool = True, action_masking: bool = False) -> None:
        if not clip > 0 or (value_clip is not None and not value_clip > 0):
            raise ValueError(f"clip and value_clip must be positive, got {clip}, {value_clip}")
        if not (value_coef >= 0 and entropy_coef >= 0):
            raise ValueError(f"value_coef and entropy_coef must be non-negative, got {value_coef}, {entropy_coef}")
        self.clip, self.value_clip, self.value_coef, self.entropy_coef = clip, value_clip, value_coef, entropy_coef
        self.normalize_advantages, self.action_masking = normalize_advantages, action_masking

    def __call__(self, actor: nn.Module, critic: nn.Module, batch: dict) -> PPOLossOutput:
        obs = batch["obs"]
        present = obs["agent_mask"].float()  # (B, C)
        if "valid" in batch:  # a step whose outcome never came (its worker died): out with all its CAVs
            present = present * batch["valid"].float().unsqueeze(-1)
        count = present.sum().clamp(min=1.0)
        logits = masked_logits(actor(obs), obs, self.action_masking)
        log_probs = torch.log_softmax(logits, dim=-1)
        log_prob = log_probs.gather(-1, batch["action"].long().unsqueeze(-1)).squeeze(-1)
        entropy = -(log_probs.exp() * log_probs).sum(-1)  # 0 * log 0 terms are 0 * (finite lowest): 0
        on = present.bool()
        # an absent row may hold anything (an inf): replaced before use, so no nan reaches a gradient either
        advantage = torch.where(on, batch["advantage"].float(), 0.0)
        if self.normalize_advantages:
            mean = _present_mean(advantage, present, count)
            std = (_present_mean((advantage - mean) ** 2, present, count)).sqrt()
            advantage = (advantage - mean) / (std + 1e-8)
        # 0 on absent rows before exp: whatever was stored there, no inf (and no nan gradient) comes of it
        log_ratio = torch.where(on, log_prob - batch["log_prob"].float(), 0.0)
        ratio = log_ratio.exp()
        clipped = ratio.clamp(1.0 - self.clip, 1.0 + self.clip)
        policy = -torch.min(ratio * advantage, clipped * advantage)
        value = critic(obs).squeeze(-1)
        target = torch.where(on, batch["return"].float(), value.detach())
        old = torch.where(on, batch["value"].float(), value.detach())
        value_loss = (value - target) ** 2
        if self.value_clip is not None:
            value_clipped = old + (value - old).clamp(-self.value_clip, self.value_clip)
            value_loss = torch.max(value_loss, (value_clipped - target) ** 2)
        policy_loss = _present_mean(policy, present, count)
        value_loss = 0.5 * _present_mean(value_loss, present, count)
        entropy_mean = _present_mean(entropy, present, count)
        loss = policy_loss + self.value_coef * value_loss - self.entropy_coef * entropy_mean
        with torch.no_grad():
            approx_kl = _present_mean((ratio - 1.0) - log_ratio, present, count)
            clip_fraction = _present_mean(((ratio - 1.0).abs() > self.clip).float(), present, count)
        return PPOLossOutput(loss, policy_loss.detach(), value_loss.detach(), entropy_mean.detach(), approx_kl,
                             clip_fraction)
