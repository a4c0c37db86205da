"""Branches: the env's observation dictionary in, per-CAV embeddings out.

A branch knows the observation layout of :class:`gitsr.envs.HighwayOffRampEnv`
(keys, CAVs in the first slots) and turns it into the tensors a reusable encoder
of :mod:`gitsr.encoders` takes; the encoder itself knows nothing of the env.
Each branch lists the observation keys it reads in ``obs_keys`` (the replay buffer
stores only those) and returns ``(B, n_cavs, out_dim)``, zero on absent CAVs.
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

__all__ = ["GridBranch", "GraphBranch", "FeatureListBranch", "NearestFeatureBranch", "VectorBranch",
           "relative_lane_features"]


def _check_width(encoder: nn.Module, width: int, what: str) -> None:
    expected = getattr(encoder, "in_dim", None)
    if expected is not None and expected != width:
        raise ValueError(f"{what} makes tokens of {width} values but its encoder "
                         f"{type(encoder).__name__} has in_dim={expected}; set in_dim: {width} in the recipe")


class GridBranch(nn.Module):
    """The scene representation SR: one occupancy-grid token per CAV, through ``encoder``.

    Args:
        encoder: a token encoder, ``encoder(tokens (B, C, D), mask (B, C))``, with ``out_dim``
            (e.g. :class:`~gitsr.encoders.SceneTransformer` or :class:`~gitsr.encoders.TokenMLP`).
        frame: ``"agent"`` (default): each CAV's own agent-centric grid, ``n_lanes * grid_cells``
            values (153 by default). ``"scene"``: the whole-road grid plus a one-hot grid of the
            CAV's own cell, ``2 * n_lanes * scene_cells`` values (1200 by default).
    """

    def __init__(self, encoder: nn.Module, frame: Literal["agent", "scene"] = "agent") -> None:
        super().__init__()
        if frame not in ("agent", "scene"):
            raise ValueError(f"frame must be 'agent' or 'scene', got {frame!r}")
        self.encoder, self.frame = encoder, frame
        self.out_dim = encoder.out_dim
        self.obs_keys = ("agent_grid", "agent_mask") if frame == "agent" else ("scene_grid", "scene_ego", "agent_mask")

    def tokens(self, obs: dict[str, Tensor]) -> Tensor:
        mask = obs["agent_mask"]
        if self.frame == "agent":
            return obs["agent_grid"].flatten(2)
        grid = obs["scene_grid"]  # (B, L, S)
        B, L, S = grid.shape
        C = mask.shape[1]
        ego = torch.zeros(B, C, L * S, dtype=grid.dtype, device=grid.device)
        where = (obs["scene_ego"][..., 0] * S + obs["scene_ego"][..., 1]).long()
        ego.scatter_(2, where.unsqueeze(-1), mask.to(grid.dtype).unsqueeze(-1))
        return torch.cat([grid.flatten(1).unsqueeze(1).expand(B, C, L * S), ego], dim=-1)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        tokens = self.tokens(obs)
        _check_width(self.encoder, tokens.shape[-1], f"GridBranch(frame={self.frame!r})")
        return self.encoder(tokens, obs["agent_mask"])


class GraphBranch(nn.Module):
    """Spatial interactions: ``encoder`` over the graph G = (N, E), CAV rows kept through M.

    Args:
        encoder: a graph encoder, ``encoder(x (B, V, F), adj (B, V, V), mask (B, V))`` returning
            per-vehicle embeddings, with ``out_dim`` (e.g. :class:`~gitsr.encoders.GraphEncoder`).
    """

    obs_keys = ("features", "adjacency", "vehicle_mask", "cav_mask", "agent_mask")

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.out_dim = encoder.out_dim

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        x = obs["features"]
        _check_width(self.encoder, x.shape[-1], "GraphBranch")
        h = self.encoder(x, obs["adjacency"], obs["vehicle_mask"])
        C = obs["agent_mask"].shape[1]  # CAVs take the first slots; M keeps the present ones
        return h[:, :C] * obs["cav_mask"][:, :C].unsqueeze(-1).to(h.dtype)


class FeatureListBranch(nn.Module):
    """The MADQN feature list: for each CAV its own row of N next to the whole flattened N.

    Args:
        encoder: a token encoder (e.g. :class:`~gitsr.encoders.TokenMLP`) with
            ``in_dim = F * (1 + V)`` (150 by default: 10 features, 14 vehicles).
    """

    obs_keys = ("features", "agent_mask")

    def __init__(self, encoder: nn.Module) -> None:
        super().__init__()
        self.encoder = encoder
        self.out_dim = encoder.out_dim

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        x, mask = obs["features"], obs["agent_mask"]
        B, V, F = x.shape
        C = mask.shape[1]
        tokens = torch.cat([x[:, :C], x.reshape(B, 1, V * F).expand(B, C, V * F)], dim=-1)
        _check_width(self.encoder, tokens.shape[-1], "FeatureListBranch")
        return self.encoder(tokens, mask)


class NearestFeatureBranch(nn.Module):
    """A feature list of fixed width under any vehicle count: each CAV's own row of N next to the rows of its
    ``k`` nearest other vehicles, nearest first.

    MADQN's :class:`FeatureListBranch` flattens the whole matrix N, so its width is fixed by the number of
    vehicles it was trained with. Here, as in HighwayEnv's kinematics observation (the ``vehicles_count``
    closest, relative to the ego), each CAV sees the ``k`` other present vehicles with the smallest
    longitudinal distance ``|X_j - X_i|`` (ties: the lower slot first), their ``X`` column made relative
    (``X_j - X_i``) and a presence flag after each row. Slots with no such vehicle are zero rows with flag 0,
    so the width does not change when the traffic is lighter or denser than in training.

    N's headway columns are per lane of the road (``4 + 2 * n_lanes`` columns), so its width still follows the
    lane count. With ``lanes="relative"`` every row (the CAV's and its neighbours') first keeps only the headways
    of its own lane and the lanes beside it (:func:`relative_lane_features`), and the width is the same on any
    road (``F = 12``).

    Args:
        encoder: a token encoder (e.g. :class:`~gitsr.encoders.TokenMLP`) with
            ``in_dim = F + k * (F + 1)`` (153 by default on the off-ramp task: 10 features; 181 with
            ``lanes="relative"`` on either task and any lane count).
        k: neighbours per CAV (default ``13``: every other vehicle of the default 14).
        lanes: ``"absolute"`` (default): N's rows as the env gives them, a headway pair per lane of the road.
            ``"relative"``: per row the headway pairs of the lanes to its right, its own and to its left, and
            whether the lanes beside it exist, so a network trained on one lane count runs on another.

    Shapes:
        - **input:** ``obs["features"]`` ``(B, V, F)``, ``obs["vehicle_mask"]`` ``(B, V)``,
          ``obs["agent_mask"]`` ``(B, C)``, the CAVs in the first ``C`` slots
        - **output:** ``(B, C, out_dim)``
    """

    obs_keys = ("features", "vehicle_mask", "agent_mask")

    def __init__(self, encoder: nn.Module, k: int = 13, lanes: Literal["absolute", "relative"] = "absolute") -> None:
        super().__init__()
        if k < 1:
            raise ValueError(f"k must be at least 1, got {k}")
        if lanes not in ("absolute", "relative"):
            raise ValueError(f"lanes must be 'absolute' or 'relative', got {lanes!r}")
        self.encoder, self.k, self.lanes = encoder, k, lanes
        self.out_dim = encoder.out_dim

    def tokens(self, obs: dict[str, Tensor]) -> Tensor:
        x, present = obs["features"], obs["vehicle_mask"].bool()
        if self.lanes == "relative":
            x = relative_lane_features(x, present)
        B, V, F = x.shape
        C = obs["agent_mask"].shape[1]
        dx = x[:, None, :, 0] - x[:, :C, None, 0]  # (B, C, V): X_j - X_i
        others = present[:, None, :] & ~torch.eye(C, V, dtype=torch.bool, device=x.device)
        dist = torch.where(others, dx.abs(), torch.full_like(dx, float("inf")))
        n = min(self.k, V)
        order = torch.sort(dist, dim=-1, stable=True).indices[..., :n]  # (B, C, n)
        rows = x[:, None].expand(B, C, V, F).gather(2, order.unsqueeze(-1).expand(B, C, n, F))  # a new tensor
        rows[..., 0] = dx.gather(2, order)
        flag = others.gather(2, order).unsqueeze(-1).to(x.dtype)
        near = torch.cat([rows * flag, flag], dim=-1)  # (B, C, n, F + 1)
        if n < self.k:  # fewer vehicle slots than k: the rest are empty
            near = torch.cat([near, near.new_zeros(B, C, self.k - n, F + 1)], dim=2)
        return torch.cat([x[:, :C], near.flatten(2)], dim=-1)

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        tokens = self.tokens(obs)
        _check_width(self.encoder, tokens.shape[-1], f"NearestFeatureBranch(k={self.k}, lanes={self.lanes!r})")
        return self.encoder(tokens, obs["agent_mask"])


def relative_lane_features(x: Tensor, present: Tensor) -> Tensor:
    """The env's matrix N with its per-lane headways taken relative to each row's own lane.

    N's columns are ``X, V, lane, type`` (``lane`` is ``1..n_lanes``, 1 the rightmost row), then the headway to
    the nearest vehicle ahead in each lane of the road, then behind (:class:`~gitsr.envs.observation.
    ObservationBuilder`). Row ``j`` in lane ``l`` keeps ``X, V, lane, type``, then the ahead headways in lanes
    ``l - 1, l, l + 1`` (right, own, left: the lanes a change right, keeping the lane and a change left lead to),
    the behind headways in the same lanes, and two flags, whether the lanes to the right and to the left exist
    (a missing lane's headways are 0). Absent rows stay all zero.

    Args:
        x: N, ``(B, V, 4 + 2 * n_lanes)``.
        present: which rows are vehicles, ``(B, V)`` bool.

    Shapes:
        - **input:** ``x`` ``(B, V, 4 + 2 * n_lanes)``, ``present`` ``(B, V)``
        - **output:** ``(B, V, 12)``
    """
    B, V, F = x.shape
    if F < 6 or (F - 4) % 2:
        raise ValueError(f"features have {F} columns; the env's matrix N has 4 + 2 * n_lanes (at least 6)")
    n_lanes = (F - 4) // 2
    lane = x[..., 2].round().long() - 1  # the row's lane index, 0 = rightmost
    beside = lane.unsqueeze(-1) + torch.tensor([-1, 0, 1], device=x.device)  # (B, V, 3): right, own, left
    exists = (beside >= 0) & (beside < n_lanes) & present.unsqueeze(-1)
    index = beside.clamp(0, n_lanes - 1)
    keep = exists.to(x.dtype)
    ahead = x[..., 4:4 + n_lanes].gather(-1, index) * keep
    behind = x[..., 4 + n_lanes:].gather(-1, index) * keep
    return torch.cat([x[..., :4] * present.unsqueeze(-1).to(x.dtype), ahead, behind, keep[..., [0, 2]]], dim=-1)


class VectorBranch(nn.Module):
    """A per-CAV vector of the observation, ``obs[key]`` ``(B, C, D)``, through a token encoder: e.g. the route
    (``route_observation=True``: lanes still to cross, distance left) beside GITSR's branches.

    Args:
        key: the observation key (default ``"route"``).
        encoder: a token encoder, ``encoder(tokens (B, C, D), mask (B, C))``, with ``out_dim``
            (e.g. :class:`~gitsr.encoders.TokenMLP`).

    Shapes:
        - **input:** ``obs[key]`` ``(B, C, D)``, ``obs["agent_mask"]`` ``(B, C)``
        - **output:** ``(B, C, out_dim)``
    """

    def __init__(self, encoder: nn.Module, key: str = "route") -> None:
        super().__init__()
        self.encoder, self.key = encoder, key
        self.out_dim = encoder.out_dim
        self.obs_keys = (key, "agent_mask")

    def forward(self, obs: dict[str, Tensor]) -> Tensor:
        if self.key not in obs:
            raise KeyError(f"VectorBranch reads the observation key {self.key!r}, which this observation lacks "
                           f"(it has {sorted(obs)}); for 'route' set the env's route_observation: true")
        tokens = obs[self.key].float()
        _check_width(self.encoder, tokens.shape[-1], f"VectorBranch(key={self.key!r})")
        return self.encoder(tokens, obs["agent_mask"])
