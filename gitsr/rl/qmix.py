"""QMIX and VDN: per-CAV Q-networks (the same branches and encoders as MADQN) mixed into one team value."""

from __future__ import annotations

import copy
from typing import Any

import torch
from lightning.pytorch.cli import OptimizerCallable
from torch import Tensor, nn

from gitsr.rl.losses import LossOutput, QMixLoss
from gitsr.rl.madqn import MADQN, _has_lazy
from gitsr.rl.targets import SoftUpdate, hard_copy

__all__ = ["QMIX"]


class QMIX(MADQN):
    r"""QMIX (Rashid et al., 2018), with VDN (Sunehag et al., 2018) as its special case, for the team reward.

    Every CAV's ``Q(s, a)_i`` comes from ``q_network`` (a :class:`gitsr.models.QNetwork`, as MADQN's); the
    ``mixer`` combines the chosen actions' values of the present CAVs into ``Q_tot(s, a)``, monotonic in each,
    so that every CAV acting greedily on its own Q acts greedily for the team (``act`` is MADQN's, action
    masks included). :class:`gitsr.models.QMixer` mixes by hypernetworks over the scene;
    :class:`gitsr.models.VDNMixer` is the sum (VDN). The loss is :class:`gitsr.rl.losses.QMixLoss` (double
    DQN and masks in the target as MADQN's); the target network and target mixer are updated together, hard
    every ``target_sync_every`` updates or soft by ``tau``. The replay must store the team reward
    (``data.per_cav_reward: false``).

    Args:
        q_network: the per-CAV Q-network.
        mixer: ``(q (B, C), obs) -> (B,)`` (default :class:`gitsr.models.QMixer`).
        optimizer, gamma, double_dqn, target_sync_every, huber_delta, tau, action_masking: as
            :class:`gitsr.rl.MADQN`'s.
    """

    #: one team value: ReplayDataModule(per_cav_reward=True) is refused before training
    team_reward_only = True
    #: each CAV's Q is a mixer input, not a return on a fixed scale: no speed_margin (gitsr.evaluation.GreedyPolicy)
    q_values_are_returns = False

    def __init__(self, q_network: nn.Module, mixer: nn.Module | None = None,
                 optimizer: OptimizerCallable = torch.optim.Adam, gamma: float = 0.9, double_dqn: bool = False,
                 target_sync_every: int = 500, huber_delta: float = 1.0, tau: float | None = None,
                 action_masking: bool = False) -> None:
        super().__init__(q_network, optimizer=optimizer, gamma=gamma, double_dqn=double_dqn,
                         target_sync_every=target_sync_every, huber_delta=huber_delta, tau=tau,
                         action_masking=action_masking)
        if mixer is None:
            from gitsr.models import QMixer

            mixer = QMixer()
        if not hasattr(mixer, "obs_keys"):
            raise ValueError(f"{type(mixer).__name__} is not a mixer: it needs obs_keys")
        self.mixer: Any = mixer
        self.target_mixer = copy.deepcopy(mixer)
        self._lazy = self._lazy or _has_lazy(mixer)
        if not self._lazy:
            self.target_mixer.requires_grad_(False)
        # in place of MADQN's DQNLoss
        self.loss_fn: Any = QMixLoss(gamma, double_dqn=double_dqn, huber_delta=huber_delta,
                                     action_masking=action_masking)

    @property
    def obs_keys(self) -> tuple[str, ...]:
        keys = set(super().obs_keys) | set(self.mixer.obs_keys)
        return tuple(sorted(keys))

    def loss(self, batch: dict) -> LossOutput:
        if self._lazy:
            self.materialize(batch["obs"])
        return self.loss_fn(self.q_network, self.target_network, self.mixer, self.target_mixer, batch)

    def on_train_batch_end(self, outputs, batch, batch_idx: int) -> None:
        self.target_update(self.q_network, self.target_network, self.global_step)
        self.target_update(self.mixer, self.target_mixer, self.global_step)

    def soft_update(self, tau: float) -> None:
        super().soft_update(tau)
        SoftUpdate(tau)(self.mixer, self.target_mixer, self.global_step)

    def sync_target(self) -> None:
        super().sync_target()
        hard_copy(self.mixer, self.target_mixer)

    @torch.no_grad()
    def materialize(self, obs: dict[str, Tensor]) -> None:
        """As MADQN's, and the mixers too (their lazy layers take the scene's width)."""
        if not self._lazy:
            return
        training = self.training
        self.eval()
        try:
            q = self.q_network(obs)[..., 0]
            self.target_network(obs)
            self.mixer(q, obs)
            self.target_mixer(q, obs)
            self.sync_target()
            self.target_network.requires_grad_(False)
            self.target_mixer.requires_grad_(False)
            self._lazy = False
        finally:
            self.train(training)

    def configure_optimizers(self):
        return self.optimizer_factory([*self.q_network.parameters(), *self.mixer.parameters()])
