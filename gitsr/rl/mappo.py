"""MAPPO and IPPO: a decentralised actor shared by every CAV, a critic per CAV (over the scene or its own inputs)."""

from __future__ import annotations

import contextlib
from typing import Any, Iterator

import lightning as L
import numpy as np
import torch
from lightning.pytorch.cli import OptimizerCallable
from torch import Tensor, nn

from gitsr.rl.advantages import ValueNorm
from gitsr.rl.device import to_device
from gitsr.rl.learner import log_episode
from gitsr.rl.losses import PPOLoss, PPOLossOutput, masked_logits
from gitsr.rl.madqn import _from_config, _has_lazy

__all__ = ["MAPPO"]


class MAPPO(L.LightningModule):
    r"""MAPPO (Yu et al., 2022, "The Surprising Effectiveness of PPO in Cooperative Multi-Agent Games"), with
    IPPO (de Witt et al., 2020) as its special case.

    One ``actor`` (a :class:`gitsr.models.QNetwork` whose outputs are the logits of each CAV's policy over its
    ``n_actions``; the same branches and encoders as MADQN's) acts for every CAV from that CAV's inputs. The
    ``critic`` gives each CAV's value: :class:`gitsr.models.SceneCritic` (MAPPO: centralised, over the scene
    and the CAV's own embedding) or a :class:`~gitsr.models.QNetwork` with one output (IPPO: from the CAV's
    own inputs). The loss is :class:`gitsr.rl.losses.PPOLoss` (clipped objective, clipped value loss, entropy
    bonus, masked log-probabilities; absent CAVs out of every term); the advantages are GAE
    (:func:`gitsr.rl.advantages.gae`, ``gamma``, ``gae_lambda``) of the rollouts of
    :class:`gitsr.rl.RolloutDataModule`, which samples actions by :meth:`sample_batch`. Gradients are clipped
    to the trainer's ``gradient_clip_val`` for the actor and the critic apart, so that large value gradients
    never shrink the policy's step.

    ``act`` (evaluation) is greedy: the most probable allowed action; with ``epsilon > 0`` each CAV takes a
    uniformly random (allowed) action with that probability.

    Args:
        actor: ``obs -> (B, C, n_actions)`` logits, with ``obs_keys`` and ``n_actions``.
        critic: ``obs -> (B, C, 1)`` values, with ``obs_keys``.
        optimizer: builds the optimizer from both networks' parameters (default ``torch.optim.Adam``).
        gamma: discount (default ``0.99``). gae_lambda: (default ``0.95``).
        clip, value_clip, value_coef, entropy_coef, normalize_advantages: :class:`~gitsr.rl.losses.PPOLoss`'s
            (defaults ``0.2``, ``0.2``, ``0.5``, ``0.01``, ``True``).
        normalize_values: the critic learns running-normalised returns (:class:`gitsr.rl.advantages.ValueNorm`;
            default ``True``, as MAPPO), so ``value_clip`` is on that scale, around the critic's output when it
            acted.
        action_masking: the policy over the allowed actions of ``obs["action_mask"]`` only (an env built with
            ``action_mask=True``): a forbidden action is never sampled (default ``False``).
    """

    #: trains on its own rollouts (gitsr.rl.RolloutDataModule), not from a replay buffer
    on_policy = True

    def __init__(self, actor: nn.Module, critic: nn.Module, optimizer: OptimizerCallable = torch.optim.Adam,
                 gamma: float = 0.99, gae_lambda: float = 0.95, clip: float = 0.2, value_clip: float | None = 0.2,
                 value_coef: float = 0.5, entropy_coef: float = 0.01, normalize_advantages: bool = True,
                 normalize_values: bool = True, action_masking: bool = False) -> None:
        super().__init__()
        numbers = (("gamma", gamma), ("gae_lambda", gae_lambda), ("clip", clip), ("value_clip", value_clip),
                   ("value_coef", value_coef), ("entropy_coef", entropy_coef))
        for name, value in numbers:
            if (value is None and name == "value_clip") or (isinstance(value, (int, float))
                                                             and not isinstance(value, bool)):
                continue
            raise ValueError(f"{name} must be a number, got {value!r}")  # also from a recipe's null
        if not (0.0 <= gamma <= 1.0 and 0.0 <= gae_lambda <= 1.0):
            raise ValueError(f"gamma and gae_lambda must be in [0, 1], got {gamma}, {gae_lambda}")
        for name, net in (("actor", actor), ("critic", critic)):
            if not hasattr(net, "obs_keys"):
                raise ValueError(f"{name} {type(net).__name__} needs obs_keys (a gitsr.models.QNetwork or "
                                 "SceneCritic)")
        if not hasattr(actor, "n_actions"):
            raise ValueError(f"actor {type(actor).__name__} needs n_actions")
        if getattr(critic, "n_actions", 1) != 1:
            raise ValueError(f"the critic gives one value per CAV: n_actions 1, got {critic.n_actions}")
        self.save_hyperparameters(ignore=[] if _from_config() else ["actor", "critic", "optimizer"])
        self.actor: Any = actor
        self.critic: Any = critic
        self.optimizer_factory = optimizer
        self.loss_fn = PPOLoss(clip, value_clip=value_clip, value_coef=value_coef, entropy_coef=entropy_coef,
                               normalize_advantages=normalize_advantages, action_masking=action_masking)
        self.gamma, self.gae_lambda, self.action_masking = gamma, gae_lambda, action_masking
        self._lazy = _has_lazy(actor) or _has_lazy(critic)
        # the critic's outputs are normalised values: values() and sample_batch() map them back
        self.value_norm = ValueNorm() if normalize_values else None
        self._sums: dict[str, Any] = {}
        self._count = 0

    @property
    def obs_keys(self) -> tuple[str, ...]:
        keys = set(self.actor.obs_keys) | set(self.critic.obs_keys) | {"agent_mask"}  # the loss's present CAVs
        if self.action_masking:
            keys.add("action_mask")
        return tuple(sorted(keys))

    def encoder_names(self) -> list[str]:
        """Every encoder of the actor's and the critic's branches."""
        return [f"{net}.branches.{i}.encoder" for net in ("actor", "critic")
                for i in range(len(getattr(self, net).branches))]

    def _tensors(self, obs: dict[str, np.ndarray]) -> dict[str, Tensor]:
        batch = {k: torch.as_tensor(obs[k]) for k in self.obs_keys}
        return batch if self.device.type == "cpu" else to_device(batch, self.device)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        """The masked logits ``(B, C, n_actions)``."""
        return masked_logits(self.actor(obs), obs, self.action_masking)

    @torch.no_grad()
    def act(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Actions ``(C,)`` for one unbatched observation: greedy, or epsilon-greedy with ``epsilon > 0``."""
        return self.act_batch({k: v[None] for k, v in obs.items()}, epsilon, rng)[0]

    @torch.no_grad()
    def act_batch(self, obs: dict[str, np.ndarray], epsilon: float, rng: np.random.Generator) -> np.ndarray:
        """Actions ``(N, C)`` for ``N`` stacked observations: the most probable allowed action of each CAV; with
        ``epsilon > 0`` a uniformly random allowed one with that probability."""
        greedy = self(self._tensors(obs)).argmax(-1).cpu().numpy()
        if epsilon <= 0:
            return greedy
        shape = obs["agent_mask"].shape
        n_actions = int(self.actor.n_actions)
        explore = rng.random(shape) < epsilon
        if self.action_masking:
            allowed = obs["action_mask"].astype(bool)
            random = np.where(allowed, rng.random((*shape, n_actions)), -1.0).argmax(-1)
        else:
            random = rng.integers(0, n_actions, shape)
        return np.where(explore, random, greedy)

    @contextlib.contextmanager
    def _acting(self) -> Iterator[None]:
        """Eval mode while acting (no dropout noise in the stored log-probabilities), the mode restored after."""
        was_training = self.training
        self.eval()
        try:
            yield
        finally:
            self.train(was_training)

    @torch.no_grad()
    def sample_batch(self, obs: dict[str, np.ndarray], rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For ``N`` stacked observations: actions sampled from each CAV's policy (Gumbel-max with ``rng``: a
        forbidden action's logit is the lowest value and never wins), their log-probabilities and the critic's
        outputs (:meth:`values`), all ``(N, C)``. Absent CAVs' log-probabilities are 0."""
        batch = self._tensors(obs)
        with self._acting():
            logits, critic = self(batch), self.critic(batch)
        log_probs = torch.log_softmax(logits.float(), dim=-1).cpu().numpy()
        gumbel = rng.gumbel(size=log_probs.shape)
        if self.action_masking:  # exactly never, not just improbably
            allowed = obs["action_mask"].astype(bool) | ~obs["agent_mask"].astype(bool)[..., None]
            gumbel = np.where(allowed, gumbel, -np.inf)
        action = (log_probs + gumbel).argmax(-1)
        log_prob = np.take_along_axis(log_probs, action[..., None], -1)[..., 0]
        log_prob = np.where(obs["agent_mask"].astype(bool), log_prob, 0.0).astype(np.float32)
        return action, log_prob, critic[..., 0].float().cpu().numpy()

    @torch.no_grad()
    def values(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """The critic's outputs ``(N, C)`` for ``N`` stacked observations: normalised values with
        ``normalize_values`` (:meth:`value_of` gives the values)."""
        with self._acting():
            return self.critic(self._tensors(obs))[..., 0].float().cpu().numpy()

    @torch.no_grad()
    def value_of(self, critic: np.ndarray) -> np.ndarray:
        """Values from the critic's outputs: the running normalisation undone (as they are without it)."""
        if self.value_norm is None:
            return critic
        mean, std = (s.cpu() for s in self.value_norm.stats())  # the buffers may be on a GPU; rollouts are not
        return (torch.as_tensor(critic, dtype=torch.float64) * std + mean).numpy()

    def transfer_batch_to_device(self, batch: dict, device: torch.device, dataloader_idx: int) -> dict:
        return batch if device.type == "cpu" or batch.get("no_update") else to_device(batch, device)

    def loss(self, batch: dict) -> PPOLossOutput:
        """The PPO loss of a minibatch (:class:`gitsr.rl.losses.PPOLoss`)."""
        if self._lazy:
            self.materialize(batch["obs"])
        if self.value_norm is not None:
            # the critic learns normalised returns; the old values (its outputs when acting) are on that scale
            present = batch["obs"]["agent_mask"].bool()
            if "valid" in batch:
                present = present & batch["valid"].bool().unsqueeze(-1)
            if self.training and present.any():
                self.value_norm.update(batch["return"][present])
            batch = {**batch, "return": self.value_norm.normalize(batch["return"])}
        return self.loss_fn(self.actor, self.critic, batch)

    def training_step(self, batch: dict, batch_idx: int) -> dict[str, Tensor] | None:
        if batch.get("no_update"):  # the end of a rollout's minibatches (gitsr.rl.rollout.NO_UPDATE): no step
            return None
        out = self.loss(batch)
        # logged on the steps the trainer writes only (as MADQN): the means since the last of them
        for name in ("loss", "policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction"):
            self._sums[name] = self._sums.get(name, 0.0) + getattr(out, name).detach()
        self._count += 1
        every = max(int(getattr(self.trainer, "log_every_n_steps", 1)), 1)
        if (self.global_step + 1) % every == 0:
            size = batch["action"].shape[0]
            for name, total in self._sums.items():
                self.log(f"train/{name}", total / self._count, on_step=True, on_epoch=False,
                         prog_bar=name == "loss", batch_size=size)
            self._sums, self._count = {}, 0
        return {"loss": out.loss}

    def configure_gradient_clipping(self, optimizer, gradient_clip_val=None, gradient_clip_algorithm=None) -> None:
        if not gradient_clip_val:
            return
        for net in (self.actor, self.critic):  # each network apart: the critic's gradients never shrink the actor's
            if gradient_clip_algorithm == "value":
                torch.nn.utils.clip_grad_value_(net.parameters(), gradient_clip_val)
            else:
                torch.nn.utils.clip_grad_norm_(net.parameters(), gradient_clip_val)

    @torch.no_grad()
    def materialize(self, obs: dict[str, Tensor]) -> None:
        """Run both networks once on ``obs``: lazy layers take the env's widths (before the optimizer is built)."""
        training = self.training
        self.eval()
        try:
            self.actor(obs)
            self.critic(obs)
            self._lazy = False
        finally:
            self.train(training)

    def on_train_epoch_end(self) -> None:
        """One epoch is one training episode: log its metrics."""
        log_episode(self)

    def configure_optimizers(self):
        return self.optimizer_factory([*self.actor.parameters(), *self.critic.parameters()])
