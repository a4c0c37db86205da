"""Evaluate a policy on the off-ramp env: the paper's four metrics, mean and spread over episodes."""

from __future__ import annotations

import argparse
import os
from typing import Any, Callable, Iterable, NamedTuple, Protocol

import numpy as np

from gitsr.envs.actions import KEEP, N_ACTIONS

__all__ = ["RandomPolicy", "KeepPolicy", "GreedyPolicy", "ResolvedPolicy", "add_speed_margin_argument",
           "speed_margin_from_flag", "check_speed_margin", "REFERENCE_POLICIES", "EpisodeHook",
           "run_episodes",
           "summarize", "resolve_policy", "evaluate",
           "render_episode", "write_video", "log_video_to_wandb", "check_output", "METRICS"]

METRICS = ("success_rate", "collisions", "mean_speed", "return")

Policy = Callable[[dict[str, np.ndarray]], np.ndarray]


class RandomPolicy:
    """Uniformly random actions for every CAV, from its own seeded generator."""

    def __init__(self, n_cavs: int, seed: int | None = None) -> None:
        self.n_cavs = n_cavs
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.rng.integers(0, N_ACTIONS, self.n_cavs)


class KeepPolicy:
    """Keep lane, keep speed (the ``keep`` reference). With ``cav_control="sumo"`` the env ignores
    actions: this fills the slot."""

    def __init__(self, n_cavs: int) -> None:
        self.action = np.full(n_cavs, KEEP)

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return self.action


class GreedyPolicy:
    """The greedy policy of a trained learner (:class:`gitsr.rl.learner.Learner`: ``act`` at epsilon 0).

    ``speed_margin > 0`` (value-based learners, whose ``q_values`` it reads): each CAV takes, among its allowed
    actions whose Q-value is within ``speed_margin * |Q*|`` of its best ``Q*``, the fastest (:func:`prefer_speed`).
    A policy-only layer at acting time, like the env's ``route_commit``: the network is unchanged.
    """

    def __init__(self, module, speed_margin: float = 0.0) -> None:
        self.module = module.eval()
        self.rng = np.random.default_rng(0)  # unused at epsilon 0; act() wants one
        self.speed_margin = check_speed_margin(speed_margin)
        if self.speed_margin and not (callable(getattr(module, "q_values", None))
                                      and getattr(module, "q_values_are_returns", False)):
            raise ValueError(f"speed_margin needs a value-based learner whose per-CAV Q-values are returns (one with "
                             f"q_values, e.g. gitsr.rl.MADQN; QMIX's are its mixer's inputs); {type(module).__name__} "
                             "has none")

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        if self.speed_margin:
            return prefer_speed(self.module.q_values(obs), self.speed_margin)
        return self.module.act(obs, 0.0, self.rng)


def check_speed_margin(speed_margin: float) -> float:
    """``speed_margin`` as a float, refused unless finite and in ``[0, 1)``."""
    if isinstance(speed_margin, bool) or not isinstance(speed_margin, (int, float)) or not 0.0 <= speed_margin < 1.0:
        raise ValueError(f"speed_margin must be a number in [0, 1) (a fraction of |Q*|), got {speed_margin!r}")
    return float(speed_margin)


def add_speed_margin_argument(parser: argparse.ArgumentParser, who: str = "a checkpoint's greedy policy") -> None:
    """``--speed-margin M`` on ``parser``, as every command that runs a checkpoint's greedy policy takes it (a float,
    default 0: the argmax). It is checked where it is used, by :func:`check_speed_margin` (a command line's
    :func:`speed_margin_from_flag`), so a bad value is one line that names the flag."""
    parser.add_argument("--speed-margin", type=float, default=0.0, metavar="M",
                        help=f"{who} takes the fastest of its actions within M * |Q*| of its best (a fraction in "
                             "[0, 1); default 0: the argmax)")


def speed_margin_from_flag(speed_margin: float) -> float:
    """The ``--speed-margin`` a script parsed, checked (:func:`check_speed_margin`) before any file is read; a bad
    value exits with one line naming the flag."""
    try:
        return check_speed_margin(speed_margin)
    except ValueError as e:
        raise SystemExit(f"--speed-margin: {e}") from None


def prefer_speed(q: np.ndarray, margin: float) -> np.ndarray:
    """Per row of ``q`` ``(..., N_ACTIONS)`` (``-inf`` where an action is not allowed), the action with the fastest
    longitudinal part (accelerate, then maintain, then decelerate: :mod:`gitsr.envs.actions`) among those within
    ``margin * |q*|`` of the row's best ``q*``, and among those the highest q (the first where equal). At
    ``margin`` 0, the argmax, exact ties going to the faster; the margin is relative, so where ``q*`` is 0 it
    keeps exact ties only. A row with no finite value gets action 0, as ``argmax`` gives; a NaN or ``+inf`` Q-value
    (a broken network) is refused."""
    from gitsr.envs.actions import N_LON

    q = np.asarray(q, np.float64)
    if np.isnan(q).any() or np.isposinf(q).any():
        raise ValueError(f"Q-values must be finite or -inf (a forbidden action), got {q.tolist()}")
    best = q.max(-1, keepdims=True)
    with np.errstate(invalid="ignore"):  # a row of -inf only: -inf - 0 * inf
        near = np.isfinite(q) & (q >= best - margin * np.abs(best))
    lon = np.arange(q.shape[-1]) % N_LON  # 0 accelerate, 1 maintain, 2 decelerate
    fastest = np.where(near, lon, N_LON).min(-1, keepdims=True)
    return np.where(near & (lon == fastest), q, -np.inf).argmax(-1)


class EpisodeHook(Protocol):
    """What :func:`run_episodes` also tells, for bookkeeping of one's own during its episodes."""

    def reset(self, env, obs: dict[str, np.ndarray]) -> None:
        """An episode starts: ``obs`` of ``env.reset``."""

    def step(self, obs: dict[str, np.ndarray], action: np.ndarray, info: dict[str, Any]) -> None:
        """``action`` was taken in ``obs`` (the observation before the step); ``info`` of the step."""

    def record(self) -> dict[str, Any]:
        """The episode is over: fields added to its result."""


def run_episodes(env, policy: Policy, seeds: Iterable[int], hook: EpisodeHook | None = None) -> list[dict[str, Any]]:
    """One episode per seed; returns each episode's ``info["metrics"]`` with ``steps`` and ``truncated`` (and
    ``hook.record()``'s fields, with a ``hook``)."""
    results = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        if hook is not None:
            hook.reset(env, obs)
        steps = 0
        while True:
            action = policy(obs)
            before = obs
            obs, _, terminated, truncated, info = env.step(action)
            if hook is not None:
                hook.step(before, np.asarray(action), info)
            steps += 1
            if terminated or truncated:
                results.append(dict(info["metrics"], steps=steps, truncated=truncated,
                                    **(hook.record() if hook is not None else {})))
                break
    return results


def summarize(per_episode: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Mean, standard deviation, min and max of each metric over episodes."""
    out = {}
    for name in METRICS:
        values = np.array([m[name] for m in per_episode], dtype=float)
        out[name] = {"mean": float(values.mean()), "std": float(values.std()),
                     "min": float(values.min()), "max": float(values.max())}
    return out


class ResolvedPolicy(NamedTuple):
    """A policy to evaluate and the env it runs on."""

    name: str  #: ``"random"``, ``"sumo"``, ``"keep"`` or ``"checkpoint:<path>"``
    env_id: str  #: the gymnasium id
    env_kwargs: dict[str, Any]  #: the env's arguments
    make_policy: Callable[[int, int], Policy]  #: ``(n_cavs, seed) -> policy``, once the env exists


REFERENCE_POLICIES = ("random", "sumo", "keep")


def resolve_policy(policy: str | None = None, checkpoint: str | None = None, env_id: str | None = None,
                   env_kwargs: dict[str, Any] | None = None, speed_margin: float = 0.0) -> ResolvedPolicy:
    """A reference policy or a checkpoint's greedy policy, with the env it runs on.

    A reference policy runs on ``env_id`` (default the off-ramp task) with ``env_kwargs``. A
    checkpoint brings the env it was trained on (its datamodule's ``env_id`` and
    ``env_kwargs``; a different ``env_id`` is refused, ``env_kwargs`` update its arguments; where they turn
    its shield off, its ``shield_hdv_cut_in``, a rule of that shield, goes with it);
    it is read with ``weights_only=True`` (:func:`gitsr.rl.checkpoint.load_checkpoint`), so
    loading it runs no code from the file. ``speed_margin``: a checkpoint's greedy policy prefers speed among its
    near-best actions (:class:`GreedyPolicy`); a reference policy has no Q-values to take it.
    """
    import gitsr
    from gitsr.envs import check_env_args

    if (policy is None) == (checkpoint is None):
        raise ValueError("give either a reference policy or a checkpoint")
    speed_margin = check_speed_margin(speed_margin)
    if speed_margin and checkpoint is None:
        raise ValueError(f"speed_margin is a learned policy's (it reads its Q-values); the reference policy {policy!r} "
                         "has none")
    if checkpoint is not None:
        from gitsr.rl.checkpoint import load_module

        module, data = load_module(checkpoint)
        trained_on = data.get("env_id", gitsr.ENV_ID)
        if env_id is not None and env_id != trained_on:
            raise ValueError(f"{checkpoint} was trained on {trained_on}, not {env_id}; its greedy policy runs on the "
                             "env it was trained on")
        check_env_args(trained_on, {} if env_kwargs is None else env_kwargs)
        given = dict(env_kwargs or {})
        env_kwargs = {**dict(data.get("env_kwargs") or {}), **given}
        from gitsr.envs.config import without_shield_rule

        # the policy without its shield (or mask): the checkpoint's rules of them go too; those given are kept
        env_kwargs = {**without_shield_rule(env_kwargs),
                      **{k: given[k] for k in ("shield_hdv_cut_in", "follower_gap") if k in given}}
        _check_network_fits(checkpoint, module, trained_on, env_kwargs)
        GreedyPolicy(module, speed_margin)  # refuses a margin the learner cannot take, before any episode
        return ResolvedPolicy(f"checkpoint:{checkpoint}", trained_on, env_kwargs,
                              lambda n_cavs, seed: GreedyPolicy(module, speed_margin))
    env_id = env_id or gitsr.ENV_ID
    check_env_args(env_id, {} if env_kwargs is None else env_kwargs)
    env_kwargs = dict(env_kwargs or {})
    if policy == "random":
        return ResolvedPolicy("random", env_id, env_kwargs, lambda n_cavs, seed: RandomPolicy(n_cavs, seed))
    if policy == "sumo":
        return ResolvedPolicy("sumo", env_id, {**env_kwargs, "cav_control": "sumo"},
                              lambda n_cavs, seed: KeepPolicy(n_cavs))
    if policy == "keep":
        return ResolvedPolicy("keep", env_id, env_kwargs, lambda n_cavs, seed: KeepPolicy(n_cavs))
    raise ValueError(f"unknown reference policy {policy!r}; choose one of {list(REFERENCE_POLICIES)}")


def _check_network_fits(checkpoint: str, module, env_id: str, env_kwargs: dict[str, Any]) -> None:
    """Refuse env arguments whose observations the checkpoint's network cannot read (other widths, missing
    keys), with :func:`gitsr.rl.data.check_learner_on_env`, the check ``gitsr fit`` makes before training."""
    import json

    from gitsr.envs import make
    from gitsr.rl.data import check_learner_on_env

    env = make(env_id, **env_kwargs)  # the env's own refusal of its arguments comes as it is
    try:
        try:
            check_learner_on_env(module, env, env_id, per_cav_reward=False)
        except ValueError as exc:
            raise ValueError(f"{checkpoint}'s network does not fit {env_id} with env arguments "
                             f"{json.dumps(env_kwargs, default=str)}: {exc}") from None
    finally:
        env.close()


def check_output(output: str | None) -> None:
    """Refuse, before any work, an output path that cannot be written (a folder, an unwritable place).

    Nothing is created here: writability is tried in the nearest folder that exists, so a command
    that fails later leaves no new folder behind; the output's folders are made when it is written.
    """
    import errno
    import tempfile
    from pathlib import Path

    if output is None:
        return
    path = Path(output)
    if path.is_dir():
        raise ValueError(f"the output {output!r} is a directory; give a file path")
    folder = path.parent
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    try:
        if not folder.is_dir():  # a file where a folder of the path should be
            raise NotADirectoryError(errno.ENOTDIR, os.strerror(errno.ENOTDIR))
        tempfile.TemporaryFile(dir=folder).close()
        if path.exists():
            with open(path, "ab"):
                pass
    except OSError as exc:
        raise ValueError(f"cannot write the output {output!r}: {exc.strerror or exc}") from None


def _n_cavs(env) -> int:
    """CAVs of an env: the length of its MultiDiscrete action."""
    shape = env.action_space.shape
    assert shape is not None
    return int(shape[0])


def check_seeds(seed: int, episodes: int) -> None:
    """Refuse evaluation seeds ``seed .. seed + episodes - 1`` outside ``[0, 2**30)`` (training episodes use
    ``[2**30, 2**31)``) and fewer than one episode."""
    from gitsr.rl.data import TRAIN_SEED_OFFSET

    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    if seed < 0 or seed + episodes > TRAIN_SEED_OFFSET:
        raise ValueError("evaluation seeds must lie in [0, 2**30): training episodes use [2**30, 2**31)")


def evaluate(policy: str | None = None, checkpoint: str | None = None, episodes: int = 10, seed: int = 0,
             env_id: str | None = None, env_kwargs: dict[str, Any] | None = None, speed_margin: float = 0.0) -> dict:
    """The four metrics of a reference policy (``"random"``, ``"sumo"``) or a checkpoint's greedy policy
    (``speed_margin``: see :class:`GreedyPolicy`; in the result where not 0).

    Episode ``k`` runs on seed ``seed + k``, which must stay below ``2**30``: training episodes
    are seeded from ``[2**30, 2**31)``, so evaluation never replays one. The random policy draws
    from its own generator seeded with ``seed``: the same arguments give the same figures.
    """
    from gitsr.envs import make

    check_seeds(seed, episodes)
    name, env_id, env_kwargs, make_policy = resolve_policy(policy, checkpoint, env_id, env_kwargs, speed_margin)
    env = make(env_id, **env_kwargs)
    try:
        act = make_policy(_n_cavs(env), seed)
        per_episode = run_episodes(env, act, range(seed, seed + episodes))
    finally:
        env.close()
    margin = {"speed_margin": float(speed_margin)} if speed_margin else {}
    return {"policy": name, "env_id": env_id, "env_kwargs": env_kwargs, **margin, "episodes": episodes, "seed": seed,
            "metrics": summarize(per_episode), "per_episode": per_episode}


def render_episode(output: str, policy: str | None = None, checkpoint: str | None = None, seed: int = 0,
                   env_id: str | None = None, env_kwargs: dict[str, Any] | None = None,
                   speed_margin: float = 0.0) -> dict:
    """Play one episode on seed ``seed`` and write its top-down view as an animated GIF or an MP4.

    The video has one frame for the start and one per step, at the simulation's pace; the
    format follows the suffix (``.gif``, or ``.mp4``: H.264 through the ffmpeg that
    ``imageio-ffmpeg`` bundles). Returns the episode's metrics with ``steps`` and ``frames``
    (and ``speed_margin``, a checkpoint's greedy policy's: see :class:`GreedyPolicy`, where not 0).
    """
    from pathlib import Path

    from gitsr.envs import make

    check_output(output)  # makes no folder: a refused format below leaves none
    if Path(output).suffix.lower() not in VIDEO_FORMATS:
        raise ValueError(f"render writes {' or '.join(VIDEO_FORMATS)} videos: give an output path ending in one, "
                         f"not {output!r}")
    check_seeds(seed, 1)
    if isinstance(env_kwargs, dict) and "render_mode" in env_kwargs:
        raise ValueError(f"render sets the env's render_mode itself ('rgb_array': the video's frames); leave it out "
                         f"of the env arguments (got render_mode={env_kwargs['render_mode']!r})")
    name, env_id, env_kwargs, make_policy = resolve_policy(policy, checkpoint, env_id, env_kwargs, speed_margin)
    env = make(env_id, **{**env_kwargs, "render_mode": "rgb_array"})  # over a checkpoint's own, if it has one
    try:
        act = make_policy(_n_cavs(env), seed)
        obs, _ = env.reset(seed=seed)
        frames: list[Any] = [env.render()]
        steps = 0
        while True:
            obs, _, terminated, truncated, info = env.step(act(obs))
            frames.append(env.render())
            steps += 1
            if terminated or truncated:
                break
        fps = env.metadata.get("render_fps", 2)
    finally:
        env.close()
    write_video(output, frames, fps)
    margin = {"speed_margin": float(speed_margin)} if speed_margin else {}
    return {"policy": name, **margin, "seed": seed, "output": str(output), "steps": steps, "frames": len(frames),
            "metrics": info["metrics"]}


VIDEO_FORMATS = (".gif", ".mp4")


def write_video(output: str, frames: list[np.ndarray], fps: float) -> None:
    """Frames ``(H, W, 3)`` uint8 as an animated GIF or an H.264 MP4, by ``output``'s suffix."""
    from pathlib import Path

    path = Path(output)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        images = [Image.fromarray(f) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=int(round(1000 / fps)), loop=0)
        return
    import imageio_ffmpeg

    h, w = frames[0].shape[:2]
    H, W = h + h % 2, w + w % 2  # yuv420p needs even sides: pad by one row / column
    writer = imageio_ffmpeg.write_frames(str(path), (W, H), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
                                         macro_block_size=1, ffmpeg_log_level="error")
    writer.send(None)
    try:
        for f in frames:
            if (h, w) != (H, W):
                f = np.pad(f, ((0, H - h), (0, W - w), (0, 0)), mode="edge")
            writer.send(np.ascontiguousarray(f))
    finally:
        writer.close()


def log_video_to_wandb(video: str, checkpoint: str | None = None, save_dir: str = "runs", project: str = "gitsr",
                       caption: str = "") -> str:
    """Log a rendered episode as media to W&B, offline; returns the run folder to ``wandb sync``.

    A checkpoint of a W&B run (``<save_dir>/<project>/<run id>/checkpoints/*.ckpt``) resumes that
    run, so ``wandb sync`` adds the video to it; otherwise a new ``render`` run is made.
    """
    from pathlib import Path

    import wandb

    run_id = None
    if checkpoint is not None:
        ckpt = Path(checkpoint).resolve()
        if ckpt.parent.name == "checkpoints" and (ckpt.parents[3] / "wandb").is_dir():
            run_id, save_dir, project = ckpt.parents[1].name, str(ckpt.parents[3]), ckpt.parents[2].name
    run = wandb.init(project=project, dir=save_dir, mode="offline", id=run_id, resume="allow" if run_id else None,
                     job_type="render")
    try:
        fmt: Any = Path(video).suffix.lower().lstrip(".")  # "gif" or "mp4"
        run.log({"episode_video": wandb.Video(video, caption=caption, format=fmt)})
        return run.dir.rsplit("/files", 1)[0]
    finally:
        run.finish()
