"""Each task's arguments as one typed, frozen configuration, checked in one place.

:class:`TaskConfig` holds what every task takes (counts, speeds, the step, the departures, the action
semantics, the reward weights every task has, SUMO's options and backend); a task's configuration
subclasses it with its own fields (:class:`OffRampConfig`, :class:`MergeConfig`). A configuration is
checked on construction, all of it, before any road is built or SUMO started: every numeric field
against its :class:`~gitsr.envs.arguments.Number` rule (its field's metadata: NaN, infinities,
booleans and out-of-range values refused, naming the field), then the choices, then the relations
between fields. :meth:`TaskConfig.from_kwargs` refuses a key that is no field, naming the fields.

A task env takes its configuration, or the same fields as keywords::

    HighwayOffRampEnv(n_hdvs=6)
    HighwayOffRampEnv(OffRampConfig(n_hdvs=6))
    HighwayOffRampEnv(config, n_hdvs=6)   # config with n_hdvs replaced (and checked again)
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
import os
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Mapping, Sequence, TypeVar

from gitsr.envs.arguments import Number, check_numbers
from gitsr.envs.sumo import BACKENDS

__all__ = ["TaskConfig", "OffRampConfig", "MergeConfig", "OWNED_SUMO_OPTIONS", "CAV_SAFETY_MODES", "POLICY_ONLY",
           "TRAINING_ONLY", "reference_env_kwargs", "task_reward", "without_shield_rule"]

C = TypeVar("C", bound="TaskConfig")

# SUMO options the env sets itself (with their short forms): the metrics, the collision rules and the
# scenario depend on them, so ``sumo_args`` may not change them
OWNED_SUMO_OPTIONS = frozenset({
    "--net-file", "-n", "--additional-files", "-a", "--route-files", "-r", "--configuration-file", "-c",
    "--step-length", "--seed", "--random", "--begin", "-b", "--end", "-e",
    "--collision.action", "--collision.mingap-factor", "--collision.check-junctions", "--time-to-teleport",
})

#: ``cav_safety`` -> (SUMO speed mode, lane-change mode) of agent-driven CAVs. "off": the agent's commands
#: are executed as given (speed mode 0: no safe-speed, acceleration or right-of-way checks; lane-change
#: mode 0: no lane change of SUMO's own and requested changes made regardless of others). "sumo": the
#: commands are executed only as far as SUMO's safety rules allow (speed mode 31: safe speed, bounded
#: acceleration and deceleration, right of way; lane-change mode 512: SUMO still makes no lane change of its
#: own, and a requested change waits until it respects the other drivers' speed and braking gaps).
#: "shield": SUMO's modes as for "off", and the joint action is made safe first by
#: :func:`gitsr.envs.shield.shield` (the executed actions are in ``info["executed_action"]``).
CAV_SAFETY_MODES = {"off": (0, 0), "sumo": (31, 512), "shield": (0, 0)}
#: the shield's rule 2c: which HDVs two lanes over may change into a CAV's target lane (``shield_hdv_cut_in``)
HDV_CUT_IN = ("all", "ahead", "ahead_left", "none")
#: the action mask's rule 3 (``follower_gap``): the braking rule, or the followers' IDM secure gap
FOLLOWER_GAPS = ("brake", "idm")
#: env arguments only a learned policy reads: its action mask (and the route mask, which is part of it) and its
#: route input. The reference policies (random, keep lane, SUMO's driver) read neither.
POLICY_ONLY = ("action_mask", "route_observation", "route_mask", "route_commit")
#: reward weights only training adds to a task's own reward (every task's default is 0): the success bonus and
#: the potential-based route and progress shaping. A policy is scored under its task's own reward with them 0.
TRAINING_ONLY = ("w_success", "w_route", "w_progress")
#: of those, the weights every evaluation has always zeroed by name; the others are named only where a policy
#: trained with them, so that the evaluations recorded before they existed keep their identities
_ALWAYS_ZEROED = ("w_success", "w_route")


def task_reward(trained_env_kwargs: Mapping[str, Any] | None = None) -> dict[str, float]:
    """The env arguments that score a policy under its task's own reward: each :data:`TRAINING_ONLY` weight 0.

    Args:
        trained_env_kwargs: the env arguments the policy trained with. Given, ``w_success`` and ``w_route`` are
            zeroed always and every other training-only weight only where the policy trained with it non-zero
            (so that evaluations recorded before that weight existed keep their argument sets and identities; a
            weight left out is 0 already). ``None``: every training-only weight is zeroed.
    """
    if trained_env_kwargs is None:
        return {k: 0.0 for k in TRAINING_ONLY}
    return {k: 0.0 for k in TRAINING_ONLY if k in _ALWAYS_ZEROED or trained_env_kwargs.get(k)}


def reference_env_kwargs(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """The env arguments a reference policy is evaluated with, on the task a learned policy is evaluated on with
    ``kwargs``: those but :data:`POLICY_ONLY`, and ``shield_hdv_cut_in`` and ``follower_gap`` (rules of the shield)
    where they do not turn the shield on. What is left (the traffic, the reward, a safety setting given) is the
    references' task."""
    return without_shield_rule({k: v for k, v in kwargs.items() if k not in POLICY_ONLY})


def without_shield_rule(kwargs: Mapping[str, Any]) -> dict[str, Any]:
    """``kwargs`` without ``shield_hdv_cut_in`` where they do not turn the shield on: a rule of the shield, which
    a configuration refuses without it; and without ``follower_gap`` where neither the shield nor the action mask
    is on (a rule of theirs)."""
    out = dict(kwargs)
    if out.get("cav_safety") != "shield":
        out.pop("shield_hdv_cut_in", None)
        if not out.get("action_mask"):
            out.pop("follower_gap", None)
    return out



def number(default: Any, **rule: Any) -> Any:
    """A numeric field: its default and its :class:`~gitsr.envs.arguments.Number` rule."""
    return field(default=default, metadata={"number": Number(**rule)})


def choice(default: Any, options: Sequence[Any]) -> Any:
    """A field that takes one of ``options``."""
    return field(default=default, metadata={"choices": tuple(options)})


@dataclass(frozen=True, kw_only=True)
class TaskConfig:
    """What every task takes. The bounds past "finite and positive" keep an episode finite: SUMO's time
    resolution is 1 ms, and ``reset`` steps through the whole departure window.

    Args:
        n_cavs: CAVs controlled by the agent (default ``4``).
        n_hdvs: human-driven vehicles (default ``10``).
        road_length: main-road length in m (default ``400``).
        n_lanes: main-road lanes (default ``3``).
        v_max: speed limit in m/s (default ``25``).
        step_length: simulation step in s (default ``0.5``).
        hdv_depart_speed: m/s, at most ``v_max`` (default ``5``).
        cav_depart_speed: m/s, at most ``v_max`` (default ``10``).
        depart_window: departure times are drawn in ``[0, depart_window]`` s (default ``10``).
        accel: CAV acceleration of the accelerate action, m/s² (default ``3``).
        decel: CAV deceleration of the decelerate action, m/s² (default ``3``).
        perception_range: m ahead and behind a CAV it perceives (default ``50``).
        grid_cells: agent-centric grid columns, odd (default ``51``, cells of 2 m).
        w_speed: weight of ``R_speed`` (default ``3``).
        w_collision: weight of ``R_collision`` (default ``9``).
        w_success: weight of ``R_success``, the number of CAVs that succeeded in the step, by the task's own
            success (the off-ramp: took its own ramp; the merge: reached the road's end), the same term in
            every task (default ``0``: not part of the paper's reward, and then not in the sum at all).
        w_route: weight of ``R_route``, potential-based route shaping (Ng, Harada and Russell, 1999): each CAV's
            ``route_gamma * Phi(s') - Phi(s)``, where ``Phi = -(lanes it still has to cross to its goal lane)
            * clip(1 - d / route_horizon, 0, 1)``, ``d`` the distance left to where it must be in that lane
            (its diverge; the end of the acceleration lane), and ``Phi = 0`` for a CAV not on the road. A
            function of the state only, so with ``route_gamma`` equal to the learner's discount the optimal
            policy is unchanged; it only pays for changing toward the goal lane early. Default ``0``: off,
            the term is reported (``info["reward_route"]``) and not summed.
        w_progress: weight of ``R_progress``, potential-based progress shaping (Ng, Harada and Russell, 1999): each
            CAV's ``route_gamma * Phi(s') - Phi(s)``, where ``Phi = -d / 100``, ``d`` the metres left to where the CAV
            succeeds (the off-ramp task: its own diverge; the merge task: the road's end; along x, the front
            bumper's: on the merge task's ramp, at a shallow angle, a metre driven gains about 0.95 m of x), clipped
            at 0, and ``Phi = 0`` for a CAV not on the road. A step pays ``gamma * dx / 100 + (1 - gamma) * d' /
            100``: the progress made, and a little for the distance still ahead. In the step a CAV enters the road
            its term is 0 (it is paid from where it entered); in the step it leaves, ``-Phi(s)``: nothing at its
            goal, the distance it had left where it collided or failed. With ``route_gamma`` equal to the learner's
            discount the sum over a CAV's steps is ``-Phi`` where it entered, which the scenario fixes, so the
            optimal policy is unchanged. It pays for progress in the step it is made rather than through the
            discounted success. Default ``0``: off, the term is reported (``info["reward_progress"]``) and not
            summed.
        route_gamma: the discount of ``R_route`` and ``R_progress`` (default ``0.99``): set it to the learner's
            ``gamma``.
        route_horizon: metres before the goal over which the pressure of ``R_route`` grows (default ``200``).
        max_episode_steps: truncation limit in steps (default ``200``).
        cav_control: ``"agent"`` (default), or ``"sumo"``: SUMO drives the CAVs with its own models and
            actions are ignored (the SUMO-native reference policy).
        cav_safety: ``"off"`` (default, the paper's setting: the agent alone keeps CAVs apart) or
            ``"sumo"``: the agent's speed and lane-change commands are executed only as far as
            SUMO's own safety rules allow (speed mode 31, lane-change mode 512; see
            :data:`CAV_SAFETY_MODES`). A collision-free task is a different task: report which setting a
            figure belongs to. ``"shield"``: the joint action of all CAVs is made safe before it is
            executed (:func:`gitsr.envs.shield.shield`: two CAVs into one gap and the like; replaced actions
            by a documented priority and fallback order), and ``info["executed_action"]`` ``(n_cavs,)`` and
            ``info["shield_replaced"]`` say what ran, so a learner can store the executed actions.
        shield_hdv_cut_in: which HDVs two lanes over the shield's rule 2c treats as changing into a CAV's
            target lane in the same step (:func:`gitsr.envs.shield.shield`): ``"all"`` (default), ``"ahead"``
            (only those whose front is ahead of the CAV's after the step: SUMO makes an edge's lane changes
            front to back, so an HDV behind sees the CAV's change before it decides its own), ``"ahead_left"`` (as
            ``"ahead"``, and only cut-ins by a change to the left, i.e. for a CAV's change to the right: SUMO's HDVs
            on these 400-m roads change right seldom or never, 24 and 0 times in 100 episodes of SUMO's driver on
            the off-ramp and merge tasks against 116 and 258 changes to the left, ``scripts/gap_acceptance.py
            --hdvs``) or ``"none"`` (a change is judged against its target lane and the other CAVs only). Only with
            ``cav_safety="shield"``: another value is refused otherwise.
        follower_gap: the gap the action mask (and so the shield, whose rule 2a it is) asks of a follower in a
            lane change's target lane (:mod:`gitsr.envs.masking`, rule 3): ``"brake"`` (default: the follower
            reacts within 1 s and brakes at 4.5 m/s² even if the CAV brakes to a stop) or ``"idm"`` (the
            followers' own IDM secure gap, which SUMO's lane changer asks for its own drivers: less behind a CAV
            faster than its follower). Only with ``action_mask=True`` or ``cav_safety="shield"``: another value
            is refused otherwise.
        action_mask: add the key ``action_mask`` ``(n_cavs, 9)`` int8 to the observation: 1 where
            an action is allowed now (lane changes that exist and into gaps that are safe, by the
            rule and numbers of :mod:`gitsr.envs.masking`; keep lane and decelerate always is).
            Nothing is enforced: a masked action is still executed as given. Default ``False``
            (the paper's observation, unchanged).
        route_observation: add the key ``route`` ``(n_cavs, 2)`` float32 to the observation: for each CAV on the
            road, what SUMO's own lane-change model plans with (its best lanes and the distance left in them),
            by the task's geometry (the route shaping's :meth:`~gitsr.envs.task.SumoTask._route_need`): the
            lanes it still has to cross to its goal lane over ``max(n_lanes - 1, 1)``, and the distance left to the
            task's point of no return (its diverge; the end of the acceleration lane, for every CAV) over
            ``road_length``, clipped to ``[0, 1]``; zeros for a CAV not on the road. Default ``False`` (the paper's
            observation, unchanged).
        route_mask: with ``action_mask=True``, also mask a lane change that adds a lane to cross to the CAV's
            goal lane (by the same lanes as ``route_observation``) while the CAV is within ``route_horizon`` of
            where it must be in that lane: off-ramp, a change away from lane 0 before the CAV's own diverge;
            merge, a change onto the acceleration lane (and a ramp CAV's, which has no lane to go back to).
            SUMO's own strategic lane changing makes no such change. Part of the reported system, as the mask
            is. Default ``False``.
        route_commit: with ``action_mask=True``, metres per lane still to cross within which a CAV commits to its
            goal lane: where a CAV with ``L`` lanes to cross (as ``route_observation``'s) is less than
            ``L * route_commit`` before where it must be in its goal lane and the mask allows a change that takes
            one away, it may only make such a change or keep its lane and decelerate (never masked), as SUMO's
            strategic lane changing does when the distance left runs short; with no such change allowed the mask
            is unchanged. Part of the reported system, as the mask is. Default ``0`` (off).
        network_cache: folder for built road networks (default ``$XDG_CACHE_HOME/gitsr/networks`` or
            ``~/.cache/gitsr/networks``; where that cannot be written, a folder in the temporary
            directory, with a warning).
        sumo_args: extra command-line options for SUMO (e.g. output files). Options the env sets
            itself (:data:`OWNED_SUMO_OPTIONS`: network, step length, seed, begin/end, collision and
            teleport rules) are refused.
        render_mode: ``None`` (default) or ``"rgb_array"``: ``render`` returns a top-down frame.
        sumo_backend: how the env reaches SUMO. ``"libsumo"``: SUMO inside this process, the
            fastest, and one simulation per process (a second env is refused while the first is
            open). ``"traci"``: a SUMO process of the env's own over a TraCI connection on a
            loopback port, any number per process, slower per step (``benchmarks/env_step.py``).
            ``"auto"`` (default): libsumo where no other open env of this process holds it, else
            TraCI; an env keeps the backend it started on until it is closed.
    """

    n_cavs: int = number(4, low=1, integer=True)
    n_hdvs: int = number(10, low=0, integer=True)
    road_length: float = number(400.0, low=0.0, low_open=True)
    n_lanes: int = number(3, low=1, integer=True)
    v_max: float = number(25.0, low=0.0, low_open=True)
    step_length: float = number(0.5, low=0.001, high=60.0)
    hdv_depart_speed: float = number(5.0, low=0.0)
    cav_depart_speed: float = number(10.0, low=0.0)
    depart_window: float = number(10.0, low=0.0, high=3600.0)
    accel: float = number(3.0, low=0.0, low_open=True)
    decel: float = number(3.0, low=0.0, low_open=True)
    perception_range: float = number(50.0, low=0.0, low_open=True)
    grid_cells: int = number(51, low=3, high=2001, integer=True)
    w_speed: float = number(3.0)
    w_collision: float = number(9.0)
    w_success: float = number(0.0)
    w_route: float = number(0.0)
    w_progress: float = number(0.0)
    route_gamma: float = number(0.99, low=0.0, high=1.0)
    route_horizon: float = number(200.0, low=0.0, low_open=True)
    max_episode_steps: int = number(200, low=1, integer=True)
    cav_control: str = choice("agent", ("agent", "sumo"))
    cav_safety: str = choice("off", tuple(CAV_SAFETY_MODES))
    shield_hdv_cut_in: str = choice("all", HDV_CUT_IN)
    follower_gap: str = choice("brake", FOLLOWER_GAPS)
    action_mask: bool = choice(False, (False, True))
    route_observation: bool = choice(False, (False, True))
    route_mask: bool = choice(False, (False, True))
    route_commit: float = number(0.0, low=0.0)
    network_cache: str | os.PathLike | None = None
    sumo_args: tuple[str, ...] = ()
    render_mode: str | None = choice(None, (None, "rgb_array"))
    sumo_backend: str = choice("auto", BACKENDS)

    #: the env class a configuration is for (set by the task: its name in error messages)
    task_name: ClassVar[str] = "the task"

    def __post_init__(self) -> None:
        numbers = check_numbers(self.numbers(), {f.name: getattr(self, f.name) for f in fields(self)})
        for name, value in numbers.items():
            object.__setattr__(self, name, value)  # as int / float / tuple
        for f in fields(self):
            options = f.metadata.get("choices")
            value = getattr(self, f.name)
            # `True in (1,)` holds and `1 in (True,)` too: the choices are compared by type as well
            if options is not None and not any(value is o or (type(value) is type(o) and value == o) for o in options):
                if f.name in ("action_mask", "route_observation", "route_mask"):
                    raise ValueError(f"{f.name} must be true or false, got {value!r}")
                shown = [o for o in options if o is not None]
                raise ValueError(f"{f.name} must be one of {sorted(shown) if f.name != 'sumo_backend' else shown}"
                                 f"{' (or None)' if None in options else ''}, got {value!r}")
        sumo_args = self.sumo_args
        if isinstance(sumo_args, str):
            raise ValueError(f"sumo_args must be a list of options, not one string: {sumo_args!r}")
        if not isinstance(sumo_args, (list, tuple)):
            raise ValueError(f"sumo_args must be a list of options, got {sumo_args!r}")
        object.__setattr__(self, "sumo_args", tuple(str(a) for a in sumo_args))
        owned = sorted({a.split("=", 1)[0] for a in self.sumo_args} & OWNED_SUMO_OPTIONS)
        if owned:
            raise ValueError(f"sumo_args may not set {owned}: the env sets these itself (its metrics, collision "
                             "rules and scenario depend on them); use the env's own arguments (e.g. step_length)")
        self._check()

    def _check(self) -> None:
        """The relations between fields (the fields themselves are checked)."""
        for name in ("hdv_depart_speed", "cav_depart_speed"):
            if getattr(self, name) > self.v_max:
                raise ValueError(f"{name} must be at most v_max={self.v_max}, got {getattr(self, name)}")
        if self.grid_cells % 2 == 0:
            raise ValueError(f"grid_cells must be odd, got {self.grid_cells}")
        if self.shield_hdv_cut_in != "all" and self.cav_safety != "shield":
            raise ValueError(f"shield_hdv_cut_in={self.shield_hdv_cut_in!r} is a rule of the shield: it needs "
                             f"cav_safety='shield', got cav_safety={self.cav_safety!r}")
        if self.follower_gap != "brake" and not (self.action_mask or self.cav_safety == "shield"):
            raise ValueError(f"follower_gap={self.follower_gap!r} is a rule of the action mask and the shield: it "
                             f"needs action_mask=True or cav_safety='shield', got action_mask={self.action_mask!r}, "
                             f"cav_safety={self.cav_safety!r}")
        if self.route_mask and not self.action_mask:
            raise ValueError("route_mask=True masks lane changes in the observation's action_mask: it needs "
                             "action_mask=True")
        if self.route_commit > 0 and not self.action_mask:
            raise ValueError(f"route_commit={self.route_commit} masks actions in the observation's action_mask: it "
                             "needs action_mask=True")

    @classmethod
    def numbers(cls) -> dict[str, Number]:
        """Every numeric field and what it may be."""
        return {f.name: f.metadata["number"] for f in fields(cls) if "number" in f.metadata}

    @classmethod
    def field_names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_kwargs(cls: type[C], kwargs: Mapping[str, Any], base: C | None = None) -> C:
        """The configuration of ``kwargs`` (on top of ``base``, where given); a key that is no field is
        refused with ``ValueError`` naming the closest field and all of them."""
        known = cls.field_names()
        for key in kwargs:
            if key not in known:
                close = difflib.get_close_matches(str(key), known, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"{cls.task_name} takes no argument {key!r}{hint}; it takes {', '.join(known)}")
        if base is None:
            return cls(**kwargs)
        if type(base) is not cls:
            raise ValueError(f"{cls.task_name} takes a {cls.__name__}, got a {type(base).__name__}")
        return dataclasses.replace(base, **kwargs)

    @classmethod
    def signature(cls) -> inspect.Signature:
        """``(config=None, *, <every field with its default>)``: the env constructor's signature."""
        params = [inspect.Parameter("config", inspect.Parameter.POSITIONAL_OR_KEYWORD, default=None,
                                    annotation=f"{cls.__name__} | None")]
        params += [inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=f.type)
                   for f in fields(cls)]
        return inspect.Signature(params)


@dataclass(frozen=True, kw_only=True)
class OffRampConfig(TaskConfig):
    """The off-ramp task's configuration: :class:`TaskConfig` and

    Args:
        cav_exits: the exit (1-based) of each CAV (default ``None``: the CAVs split evenly over the exits
            in order, ``(1, 1, 2, 2)``; :attr:`exit_of_cav`).
        exits: diverge positions in m, at least one (default ``(250, 370)``).
        intention_length: ``L_I``, reward area before each exit in m (default ``50``).
        w_intention: ``w3``, weight of ``R_intention`` (default ``15``).
    """

    cav_exits: tuple[int, ...] | None = number(None, low=1, integer=True, each=True, optional=True)
    exits: tuple[float, ...] = number((250.0, 370.0), low=0.0, low_open=True, each=True)
    intention_length: float = number(50.0, low=0.0, low_open=True)
    w_intention: float = number(15.0)

    task_name: ClassVar[str] = "HighwayOffRampEnv"

    def _check(self) -> None:
        super()._check()
        if not self.exits:
            raise ValueError("exits must give at least one off-ramp position, got none")
        exits = self.exit_of_cav
        if len(exits) != self.n_cavs or not all(1 <= e <= len(self.exits) for e in exits):
            raise ValueError(f"cav_exits must give an exit in 1..{len(self.exits)} for each of the {self.n_cavs} "
                             f"CAVs, got {list(exits)}")

    @property
    def exit_of_cav(self) -> tuple[int, ...]:
        """Each CAV's exit: ``cav_exits``, or the CAVs split evenly over the exits in order."""
        if self.cav_exits is not None:
            return self.cav_exits
        return tuple(i * len(self.exits) // self.n_cavs + 1 for i in range(self.n_cavs))


@dataclass(frozen=True, kw_only=True)
class MergeConfig(TaskConfig):
    """The merge task's configuration: :class:`TaskConfig` and

    Args:
        n_ramp_cavs: of the CAVs, starting on the ramp (default ``None``: ``n_cavs // 2``).
        n_ramp_hdvs: of the HDVs, starting on the ramp (default ``None``: ``round(0.3 * n_hdvs)``).
        merge_x: where the ramp joins, m (default ``150``).
        accel_length: the acceleration lane, m (default ``100``).
        ramp_length: m (default ``100``). ``ramp_length`` and ``accel_length`` leave room for the
            junctions: the ramp must start 5 m after the road's start, the acceleration lane end 25 m
            before its end.
        w_merge: weight of ``R_merge`` (default ``5``).
    """

    n_ramp_cavs: int | None = number(None, low=0, integer=True, optional=True)
    n_ramp_hdvs: int | None = number(None, low=0, integer=True, optional=True)
    merge_x: float = number(150.0, low=0.0)
    accel_length: float = number(100.0, low=20.0)
    ramp_length: float = number(100.0, low=20.0)
    w_merge: float = number(5.0)

    task_name: ClassVar[str] = "HighwayMergeEnv"

    def _check(self) -> None:
        super()._check()
        if not 0 <= self.ramp_cavs <= self.n_cavs:
            raise ValueError(f"n_ramp_cavs must be in 0..n_cavs={self.n_cavs}, got {self.n_ramp_cavs}")
        if not 0 <= self.ramp_hdvs <= self.n_hdvs:
            raise ValueError(f"n_ramp_hdvs must be in 0..n_hdvs={self.n_hdvs}, got {self.n_ramp_hdvs}")
        if self.merge_x < 0.95 * self.ramp_length + 5 or self.merge_x + self.accel_length > self.road_length - 25:
            raise ValueError(f"the ramp ({self.ramp_length} m before merge_x={self.merge_x}) must start after x = 5 m "
                             f"and the acceleration lane end ({self.merge_x + self.accel_length} m) 25 m before the "
                             f"road's end ({self.road_length} m)")

    @property
    def ramp_cavs(self) -> int:
        """CAVs starting on the ramp: ``n_ramp_cavs``, or half of them."""
        return self.n_cavs // 2 if self.n_ramp_cavs is None else self.n_ramp_cavs

    @property
    def ramp_hdvs(self) -> int:
        """HDVs starting on the ramp: ``n_ramp_hdvs``, or 30 % of them."""
        return int(round(0.3 * self.n_hdvs)) if self.n_ramp_hdvs is None else self.n_ramp_hdvs

