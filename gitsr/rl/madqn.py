"""Multi-agent DQN as a LightningModule: one Q-network, Q-values for every CAV, a shared reward."""

from __future__ import annotations

import copy
import math
from typing import Any

import lightning as L
import numpy as np
import torch
from lightning.pytorch.cli import OptimizerCallable
from torch import Tensor, nn

from gitsr.rl.device import to_device
from gitsr.rl.learner import log_episode
from gitsr.rl.losses import DQNLoss, LossOutput
from gitsr.rl.targets import HardUpdate, SoftUpdate, hard_copy

__all__ = ["MADQN"]


def _from_config() -> bool:
    try:  # Lightning's own marker of a module being built by LightningCLI
        from lightning.pytorch.core.mixins.hparams_mixin import _given_hyperparameters
    except ImportError:
        return False
    return _given_hyperparameters.get() is not None


def _has_lazy(module: nn.Module) -> bool:
    return any(torch.nn.parameter.is_lazy(p) for p in module.parameters())


class MADQN(L.LightningModule):
    r"""MADQN (GITSR paper, "Decision-making with RL"): DQN with one network for all CAVs.

    The parts: the loss is :class:`gitsr.rl.losses.DQNLoss` (the TD target, double DQN, masks, n-step
    discounts, importance weights; it also gives each transition's TD error), the target network a copy of
    the online one updated by :class:`gitsr.rl.targets.HardUpdate` (every ``target_sync_every`` updates) or
    :class:`~gitsr.rl.targets.SoftUpdate` (``tau``). ``r_i`` is the shared reward ``r`` (the paper's), or CAV
    ``i``'s own with ``ReplayDataModule(per_cav_reward=True)``. Gradient clipping is the trainer's
    ``gradient_clip_val``. Each training step returns ``{"loss", "td_errors"}``: a prioritized replay
    buffer takes its new priorities from there (:class:`gitsr.rl.data.PriorityFeedback`); the module never
    reaches into its datamodule for them.

    Experience comes from :class:`gitsr.rl.ReplayDataModule`, which calls :meth:`act`.

    Args:
        q_network: ``obs -> (B, C, n_actions)`` with ``obs_keys`` (a :class:`gitsr.models.QNetwork`).
        optimizer: builds the optimizer from the parameters (default ``torch.optim.Adam``;
            the recipes set the paper's ``lr: 1e-4``).
        gamma: discount (default ``0.9``).
        double_dqn: use double DQN targets (default ``False``).
        target_sync_every: updates between hard target syncs (default ``500``).
        tau: soft target updates instead: after every update
            ``target <- tau * online + (1 - tau) * target`` (default ``None``: hard syncs).
        huber_delta: (default ``1.0``).
        action_masking: act, and take the target's max (and double DQN's argmax), over the allowed
            actions only: those of the observation's ``action_mask`` (an env built with
            ``action_mask=True``; see :mod:`gitsr.envs.masking`). Exploration draws uniformly among
            the allowed actions. Default ``False``.
        reward_scale: multiplies every reward in the TD target (:class:`~gitsr.rl.losses.DQNLoss`): the optimal
            policy is unchanged, the Q-values are on that scale (e.g. ``0.1`` with a success term of 1000, whose
            TD errors would sit far in the Huber loss's linear part). Finite and positive; default ``1.0``.
    """

    def __init__(self, q_network: nn.Module, optimizer: OptimizerCallable = torch.optim.Adam, gamma: float = 0.9,
                 double_dqn: bool = False, target_sync_every: int = 500, huber_delta: float = 1.0,
                 tau: float | None = None, action_masking: bool = False, reward_scale: float = 1.0) -> None:
        super().__init__()
        for name, value in (("gamma", gamma), ("huber_delta", huber_delta), ("tau", tau),
                            ("reward_scale", reward_scale)):
            if (value is None and name == "tau") or (isinstance(value, (int, float)) and not isinstance(value, bool)):
                continue
            raise ValueError(f"{name} must be a number, got {value!r}")  # also from a recipe's null
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        if not (math.isfinite(reward_scale) and reward_scale > 0):
            raise ValueError(f"reward_scale must be finite and > 0 (a scale that keeps the optimal policy), got "
                             f"{reward_scale}")
        hard = HardUpdate(target_sync_every)  # checks it, also where tau is given
        self.target_update: HardUpdate | SoftUpdate = SoftUpdate(tau) if tau is not None else hard
        # From a LightningCLI config the hyperparameters are that config (class paths and init args), which
        # load_from_checkpoint rebuilds the network from; built in Python the network and optimizer are
        # objects, not hyperparameters: load_from_checkpoint(path, q_network=...) then.
        self.save_hyperparameters(ignore=[] if _from_config() else ["q_network", "optimizer", "mixer"])
        self.q_network: Any = q_network  # a QNetwork: obs_keys, n_actions
        self.target_network = copy.deepcopy(q_network)
        self._lazy = _has_lazy(q_network)  # lazy layers (in_dim: null): widths set by materialize()
        if not self._lazy:
            self.target_network.requires_grad_(False)
        self.optimizer_factory = optimizer
        self.loss_fn = DQNLoss(gamma, double_dqn=double_dqn, huber_delta=huber_delta, action_masking=action_masking,
                               reward_scale=reward_scale)
        self.gamma, self.double_dqn = gamma, double_dqn
        self.target_sync_every, self.huber_delta, self.tau = target_sync_every, huber_delta, tau
        self.action_masking = action_masking
        self._loss_sum: Any = 0.0  # training loss since it was last logged (a tensor once added to)
        self._loss_count = 0

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """What the replay stores and :meth:`act` reads: the network's keys (and ``action_mask``)."""
        keys = tuple(self.q_network.obs_keys)
        return (*keys, "action_mask") if self.action_masking and "action_mask" not in keys else keys

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        return self.q_network(obs)

    def encoder_names(self) -> list[str]:
        """Every branch's encoder: ``q_network.branches.<i>.encoder``."""
        return [f"q_network.branches.{i}.encoder" for i in range(len(self.q_network.branches))]

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions for one (unbatched) env observation, each CAV exploring on its own."""
        return self.act_batch({k: v[None] for k, v in obs.items()}, epsilon, rng)[0]

    @torch.no_grad()
    def act_batch(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Epsilon-greedy actions ``(N, n_agents)`` for ``N`` stacked observations, in one forward.

        Every CAV of every env explores on its own with probability ``epsilon``; the draws are
        ``rng.random((N, n_agents))`` then ``rng.integers(0, n_actions, (N, n_agents))``, so for
        ``N = 1`` they are those of :meth:`act`.
        """
        shape = obs["agent_mask"].shape
        n_actions = int(self.q_network.n_actions)
        explore = rng.random(shape) < epsilon
        if self.action_masking:  # uniform among the allowed: the allowed action with the largest draw
            allowed = obs["action_mask"].astype(bool)
            action = np.where(allowed, rng.random((*shape, n_actions)), -1.0).argmax(-1)
        else:
            action = rng.integers(0, n_actions, shape)
        if not explore.all():
            greedy = self._masked_q(obs).argmax(-1).cpu().numpy()
            action = np.where(explore, action, greedy)
        return action

    #: each CAV's Q-value is its own return estimate, on one scale across CAVs (gitsr.evaluation's speed_margin)
    q_values_are_returns = True

    @torch.no_grad()
    def q_values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """``(n_agents, n_actions)`` float32: each CAV's Q-values in one (unbatched) env observation, ``-inf``
        where the action mask forbids (with ``action_masking``): what the greedy policy takes the argmax of."""
        return self._masked_q({k: v[None] for k, v in obs.items()})[0].float().cpu().numpy()

    def _masked_q(self, obs: dict[str, np.ndarray]) -> Tensor:
        batch = {k: torch.as_tensor(obs[k]) for k in self.obs_keys}
        if self.device.type != "cpu":
            batch = to_device(batch, self.device)
        q = self.q_network(batch)
        if self.action_masking:
            q = q.masked_fill(~batch["action_mask"].bool(), -torch.inf)
        return q

    def transfer_batch_to_device(self, batch: dict, device: torch.device, dataloader_idx: int) -> dict:
        if device.type == "cpu":  # the sampled batch is already there: skip Lightning's walk over ~20 tensors
            return batch
        return to_device(batch, device)  # one host-to-device copy, not one per tensor

    def loss(self, batch: dict) -> LossOutput:
        """The TD loss of a sampled batch and its transitions' TD errors (:class:`gitsr.rl.losses.DQNLoss`)."""
        if self._lazy:
            self.materialize(batch["obs"])
        return self.loss_fn(self.q_network, self.target_network, batch)

    def td_loss(self, batch: dict) -> Tensor:
        """The TD loss of a sampled batch alone."""
        return self.loss(batch).loss

    def training_step(self, batch: dict, batch_idx: int) -> dict[str, Tensor]:
        loss, td_errors = self.loss(batch)
        # self.log costs about 1 ms, an eighth of an update: call it only on the steps the trainer writes
        # (Lightning writes when (global_step + 1) % log_every_n_steps == 0), with the mean loss since the last
        self._loss_sum = self._loss_sum + loss.detach()
        self._loss_count += 1
        every = max(int(getattr(self.trainer, "log_every_n_steps", 1)), 1)
        if (self.global_step + 1) % every == 0:
            self.log("train/loss", self._loss_sum / self._loss_count, on_step=True, on_epoch=False, prog_bar=True,
                     batch_size=batch["reward"].shape[0])
            self._loss_sum, self._loss_count = 0.0, 0
        return {"loss": loss, "td_errors": td_errors}

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        self.target_update(self.q_network, self.target_network, self.global_step)

    def soft_update(self, tau: float) -> None:
        """``target <- tau * online + (1 - tau) * target`` now (:class:`gitsr.rl.targets.SoftUpdate`)."""
        SoftUpdate(tau)(self.q_network, self.target_network, self.global_step)

    @torch.no_grad()
    def materialize(self, obs: dict[str, Tensor]) -> None:
        """Run the networks once on ``obs``: lazy layers (``in_dim: null``) take the env's widths, then the
        target network copies the online one. Called before training, so the optimizer sees real
        parameters and the target is a copy of the online network, not another random draw."""
        training = self.training
        self.eval()
        try:
            self.q_network(obs)
            if self._lazy:
                self.target_network(obs)
                self.sync_target()
                self.target_network.requires_grad_(False)
                self._lazy = False
        finally:
            self.train(training)

    def sync_target(self) -> None:
        """``target <- online`` now."""
        hard_copy(self.q_network, self.target_network)

    def on_train_epoch_end(self) -> None:
        """One epoch is one training episode: log its metrics."""
        log_episode(self)

    def configure_optimizers(self):
        return self.optimizer_factory(self.q_network.parameters())
