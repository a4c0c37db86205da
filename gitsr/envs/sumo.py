"""The task-independent SUMO core: the process's libsumo session, scenario departures, the bulk
state read, and road networks built from plain XML with netconvert (cached on disk)."""

from __future__ import annotations

import os
import subprocess
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Sequence

from gitsr.envs.arguments import Number, check_numbers

__all__ = ["SumoError", "SumoSession", "Departure", "sumo_home", "netconvert", "write_plain_xml", "cached_build",
           "default_cache_root", "STATE_VARS"]


class SumoError(RuntimeError):
    """SUMO or netconvert refused or failed (its own reason in the message, or on stderr)."""


def sumo_home() -> str:
    """The SUMO installation of the ``eclipse-sumo`` wheel this package depends on."""
    import sumo  # the eclipse-sumo wheel; importing it starts nothing

    return sumo.SUMO_HOME


def _libsumo():
    import libsumo

    return libsumo


def _state_vars() -> tuple[int, ...]:
    from libsumo import constants as tc

    return (tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_LANE_ID)


#: what the one bulk read per step returns for every vehicle: position (x, y), speed, lane id
STATE_VARS = ("position", "speed", "lane_id")


class SumoSession:
    """The process's one libsumo simulation and the env that owns it.

    libsumo holds one simulation per process: a second env that loaded its scenario would
    silently take over the first one's. An env :meth:`claim` s the session before it loads;
    a claim while another open env owns it raises ``RuntimeError``; :meth:`release` (on the
    owner's ``close``) closes the simulation and frees the session.
    """

    _owner: "weakref.ref | None" = None
    _running = False

    @classmethod
    def claim(cls, env) -> None:
        other = cls._owner() if cls._owner is not None else None
        if other is not None and other is not env and not getattr(other, "_closed", True):
            raise RuntimeError(
                f"another {type(other).__name__} is running in this process; libsumo runs one simulation per "
                "process, so a second env would silently take over the first one's simulation. Close the "
                "first env, or run each env in its own process (e.g. gymnasium.vector.AsyncVectorEnv)."
            )
        cls._owner = weakref.ref(env)

    @classmethod
    def owns(cls, env) -> bool:
        return cls._owner is not None and cls._owner() is env

    @classmethod
    def load(cls, options: Sequence[str]) -> None:
        """Start SUMO with ``options``, or load them into the running simulation."""
        libsumo = _libsumo()
        try:
            if cls._running:
                libsumo.load(list(options))
            else:
                libsumo.start(["sumo", *options])
                cls._running = True
        except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
            if cls._running:  # a failed load leaves no simulation: start afresh next time
                try:
                    libsumo.close()
                except Exception:
                    pass
                cls._running = False
            raise SumoError(f"SUMO failed to load the scenario (its own message is on stderr): {exc}") from exc

    @classmethod
    def release(cls, env) -> None:
        if not cls.owns(env):
            return
        if cls._running:
            try:
                _libsumo().close()
            finally:
                cls._running = False
        cls._owner = None

    @staticmethod
    def subscribe(vid: str) -> None:
        """Add a departed vehicle to the bulk read."""
        _libsumo().vehicle.subscribe(vid, _state_vars())

    @staticmethod
    def read() -> dict[str, tuple[tuple[float, float], float, str]]:
        """The one bulk read of a step: vehicle id -> ``((x, y), speed, lane id)``."""
        pos, speed, lane = _state_vars()
        return {vid: (res[pos], res[speed], res[lane])
                for vid, res in _libsumo().vehicle.getAllSubscriptionResults().items()}


@dataclass(frozen=True)
class Departure:
    """One vehicle of a hand-made scenario, passed as ``reset(options={"departures": [...]})``.

    Args:
        kind: ``"cav"`` or ``"hdv"``.
        index: slot within its kind, ``0 .. n_cavs - 1`` or ``0 .. n_hdvs - 1``.
        time: departure time in seconds.
        lane: departure lane, 0 = rightmost (of the road the task starts the vehicle on).
        x: front-bumper position along the road (default: the vehicle's back at the road start).
        speed: departure speed in m/s (default: the env's departure speed for the kind).
    """

    kind: str
    index: int
    time: float = 0.0
    lane: int = 0
    x: float | None = None
    speed: float | None = None

    #: what each numeric field may be; the env checks the rest against its road (lanes, x, v_max)
    NUMBERS: ClassVar[dict[str, Number]] = {
        "index": Number(low=0, integer=True), "time": Number(low=0.0), "lane": Number(low=0, integer=True),
        "x": Number(optional=True), "speed": Number(low=0.0, optional=True)}

    def __post_init__(self) -> None:
        if self.kind not in ("cav", "hdv"):
            raise ValueError(f"Departure.kind must be 'cav' or 'hdv', got {self.kind!r}")
        try:
            check_numbers(self.NUMBERS, vars(self))
        except ValueError as exc:
            raise ValueError(f"Departure({self.kind!r}, ...): {exc}") from None


def write_plain_xml(directory: Path, nodes: Sequence[str], edges: Sequence[str],
                    connections: Sequence[str]) -> None:
    """netconvert's plain-XML inputs ``net.nod.xml``, ``net.edg.xml``, ``net.con.xml`` from element rows."""
    for name, root, rows in (("net.nod.xml", "nodes", nodes), ("net.edg.xml", "edges", edges),
                             ("net.con.xml", "connections", connections)):
        (directory / name).write_text(f"<{root}>\n  " + "\n  ".join(rows) + f"\n</{root}>\n")


def netconvert(directory: Path, extra: Sequence[str] = ()) -> Path:
    """Run SUMO's netconvert on the plain XML in ``directory``; returns the ``net.net.xml``."""
    home = sumo_home()
    binary = os.path.join(home, "bin", "netconvert")
    out = directory / "net.net.xml"
    cmd = [
        binary,
        "--node-files", str(directory / "net.nod.xml"),
        "--edge-files", str(directory / "net.edg.xml"),
        "--connection-files", str(directory / "net.con.xml"),
        "--output-file", str(out),
        "--offset.disable-normalization", "true",  # keep x = 0 at the road start
        "--no-turnarounds", "true",
        "--no-warnings", "true",
        *extra,
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                              env={**os.environ, "SUMO_HOME": home})
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise SumoError(f"netconvert could not run ({binary}): {exc}") from exc
    if proc.returncode != 0:
        raise SumoError(f"netconvert failed with exit code {proc.returncode}:\n{proc.stderr.strip()}")
    return out


def default_cache_root() -> Path:
    """``$XDG_CACHE_HOME/gitsr/networks`` (or ``~/.cache/gitsr/networks``), where networks are cached.

    Where that folder cannot be written (a read-only home, say), a folder in the system's
    temporary directory is used instead, with a warning that names the variable to set.
    """
    import tempfile
    import warnings

    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    root = Path(base) / "gitsr" / "networks"
    problem = _unwritable(root)
    if problem is None:
        return root
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    fallback = Path(tempfile.gettempdir()) / f"gitsr-{uid}" / "networks"
    if _unwritable(fallback) is not None:
        raise RuntimeError(f"cannot cache road networks in {root} ({problem}) nor in {fallback}: set XDG_CACHE_HOME "
                           "to a writable folder or pass network_cache=")
    warnings.warn(f"cannot cache road networks in {root} ({problem}); using {fallback}. Set XDG_CACHE_HOME to a "
                  "writable folder (or pass network_cache=) to keep them across reboots.", RuntimeWarning, stacklevel=2)
    return fallback


def _unwritable(folder: Path) -> str | None:
    """Why ``folder`` cannot hold new files, or ``None`` if it can (tried, not guessed: root passes access())."""
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        return f"{type(exc).__name__}: {exc.strerror or exc}"
    return None


def cached_build(cache_root: str | os.PathLike, kind: str, params: dict[str, Any],
                 build: Callable[[Path], dict[str, Any]], load: Callable[[Path, dict[str, Any]], Any]) -> Any:
    """Build a road once per ``kind`` and ``params`` (and SUMO version) into ``cache_root``.

    ``build(folder)`` writes the network into an empty folder and returns what describes it
    (JSON-serialisable), stored as ``network.json``; ``load(folder, description)`` makes the
    road object, and may raise to mark a damaged entry. A build is written to a private
    folder and renamed into place, so concurrent processes never read a half-written
    network; a damaged entry (a truncated file, say) is rebuilt.
    """
    import hashlib
    import json
    import shutil
    import tempfile
    from importlib.metadata import version

    key = hashlib.sha256(json.dumps([kind, params, version("eclipse-sumo")] if kind else
                                    [params, version("eclipse-sumo")]).encode()).hexdigest()[:16]
    root = Path(cache_root)
    folder = root / key

    def read():
        try:
            return load(folder, json.loads((folder / "network.json").read_text()))
        except (OSError, ValueError, TypeError, KeyError):
            return None

    net = read()
    if net is not None:
        return net
    problem = _unwritable(root)
    if problem is not None:
        raise RuntimeError(f"cannot build the road network into the cache folder {root} ({problem}): "
                           "pass a writable network_cache")
    tmp = Path(tempfile.mkdtemp(prefix=f".{key}-", dir=root))
    try:
        description = build(tmp)
        (tmp / "network.json").write_text(json.dumps(description))
        if folder.exists() and read() is None:  # damaged: move it aside, then replace it
            aside = root / f".{key}-broken-{os.getpid()}"
            try:
                folder.rename(aside)
            except OSError:  # another process moved it first
                pass
            shutil.rmtree(aside, ignore_errors=True)
        try:
            tmp.rename(folder)
        except OSError:  # another process got there first: use its build
            pass
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    net = read()
    if net is None:
        raise RuntimeError(f"the cached road network in {folder} is damaged and could not be replaced: delete the folder")
    return net
