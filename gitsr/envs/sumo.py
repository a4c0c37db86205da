"""The task-independent SUMO core: the simulation an env drives (this process's libsumo, or a SUMO process
of its own over TraCI), scenario departures, the bulk state read, and road networks built from plain XML
with netconvert (cached on disk)."""

from __future__ import annotations

import functools
import os
import subprocess
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping, Sequence

from gitsr.envs.arguments import Number, check_numbers

__all__ = ["SumoError", "BACKENDS", "LibsumoSession", "TraciSession", "open_session",
           "Departure", "sumo_home", "netconvert", "write_plain_xml", "cached_build",
           "default_cache_root", "STATE_VARS"]


class SumoError(RuntimeError):
    """SUMO or netconvert refused or failed (its own reason in the message, or on stderr)."""


def sumo_home() -> str:
    """The SUMO installation of the ``eclipse-sumo`` wheel this package depends on."""
    import sumo  # the eclipse-sumo wheel; importing it starts nothing

    return sumo.SUMO_HOME


@functools.cache  # asked every step
def _state_vars() -> tuple[int, ...]:
    from traci import constants as tc  # the same codes as libsumo's

    return (tc.VAR_POSITION, tc.VAR_SPEED, tc.VAR_LANE_ID)


@functools.cache
def _event_vars() -> tuple[int, ...]:
    from traci import constants as tc

    return (tc.VAR_DEPARTED_VEHICLES_IDS, tc.VAR_ARRIVED_VEHICLES_IDS, tc.VAR_COLLIDING_VEHICLES_NUMBER)


#: what the one bulk read per step returns for every vehicle: position (x, y), speed, lane id
STATE_VARS = ("position", "speed", "lane_id")

#: how an env reaches SUMO (the ``sumo_backend`` argument of every task)
BACKENDS = ("auto", "libsumo", "traci")


class _Session:
    """The SUMO simulation an env drives and the API it drives it by (``api``: ``.vehicle``, ``.simulation``,
    ``.route``, ``.edge``, ``simulationStep`` — the libsumo module and a TraCI connection have the same)."""

    backend: str
    api: Any

    def load(self, options: Sequence[str]) -> None:
        """Start SUMO with ``options``, or load them into the running simulation."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def events(self) -> tuple[Any, Sequence[str], Sequence[str]]:
        """The step's collisions, arrived and departed vehicle ids."""
        simulation = self.api.simulation
        return simulation.getCollisions(), simulation.getArrivedIDList(), simulation.getDepartedIDList()

    def subscribe(self, vid: str) -> None:
        """Add a departed vehicle to the bulk read."""
        self.api.vehicle.subscribe(vid, _state_vars())

    def read(self) -> tuple[Mapping[str, Mapping[int, Any]], tuple[int, ...]]:
        """The one bulk read of a step: vehicle id -> its subscription results (variable code -> value), and the
        codes of position ``(x, y)``, speed and lane id in them (:data:`STATE_VARS`)."""
        return self.api.vehicle.getAllSubscriptionResults(), _state_vars()


class LibsumoSession(_Session):
    """This process's in-process SUMO (libsumo): the fastest way to SUMO, and one simulation per process.

    A second env that loaded its scenario into it would silently take over the first one's, so an env
    claims it on creating the session; a claim while another open env holds it raises ``RuntimeError``, and
    :meth:`close` (on the holder's ``close``) closes the simulation and frees it.
    """

    backend = "libsumo"
    _owner: ClassVar[weakref.ref | None] = None
    _running: ClassVar[bool] = False

    def __init__(self, env) -> None:
        other = self.holder()
        if other is not None and other is not env:
            raise RuntimeError(
                f"another {type(other).__name__} is running on this process's libsumo; libsumo runs one simulation "
                "per process, so a second env would silently take over the first one's simulation. Close the first "
                "env, give this one sumo_backend='traci' (or 'auto', the default) to run it on a SUMO process of its "
                "own, or run each env in its own process (e.g. gymnasium.vector.AsyncVectorEnv).")
        LibsumoSession._owner = weakref.ref(env)
        import libsumo

        self.api = libsumo
        self._env = weakref.ref(env)

    @staticmethod
    def holder() -> Any:
        """The open env that holds this process's libsumo, or ``None``."""
        env = LibsumoSession._owner() if LibsumoSession._owner is not None else None
        return env if env is not None and not getattr(env, "_closed", True) else None

    def load(self, options: Sequence[str]) -> None:
        libsumo = self.api
        try:
            if LibsumoSession._running:
                libsumo.load(list(options))
            else:
                libsumo.start(["sumo", *options])
                LibsumoSession._running = True
        except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
            if LibsumoSession._running:  # a failed load leaves no simulation: start afresh next time
                try:
                    libsumo.close()
                except Exception:
                    pass
                LibsumoSession._running = False
            raise SumoError(f"SUMO failed to load the scenario (its own message is on stderr): {exc}") from exc

    def close(self) -> None:
        if LibsumoSession._owner is None or LibsumoSession._owner() is not self._env():
            return
        if LibsumoSession._running:
            try:
                self.api.close()
            finally:
                LibsumoSession._running = False
        LibsumoSession._owner = None


class TraciSession(_Session):
    """A SUMO process of the env's own, driven over a TraCI connection on a loopback port: any number of
    envs in one process, at the cost of a socket round trip per call (``benchmarks/env_step.py``)."""

    backend = "traci"

    def __init__(self) -> None:
        self.api: Any = None
        self._proc: subprocess.Popen | None = None
        self._stderr: Any = None
        self._finalizer: Any = None

    def load(self, options: Sequence[str]) -> None:
        try:
            if self.api is None:
                self._start(options)
            else:
                self.api.load(list(options))
        except Exception as exc:  # traci's TraCIException / FatalTraCIError, OSError
            reason = self._reason()
            self.close()  # a failed load leaves no simulation: start afresh next time
            raise SumoError(f"SUMO failed to load the scenario: {reason or exc}") from exc
        self.api.simulation.subscribe(_event_vars())  # a load drops every subscription

    def events(self) -> tuple[Any, Sequence[str], Sequence[str]]:
        """As :meth:`_Session.events`, in fewer round trips: the ids come with the step's answer (a
        subscription), and the collisions are asked for only in a step that has some."""
        departed, arrived, n_colliding = _event_vars()
        res = self.api.simulation.getSubscriptionResults()
        collisions = self.api.simulation.getCollisions() if res[n_colliding] else ()
        return collisions, res[arrived], res[departed]

    def _start(self, options: Sequence[str]) -> None:
        import contextlib
        import io
        import tempfile

        import sumolib
        import traci

        port = sumolib.miscutils.getFreeSocketPort()
        self._stderr = tempfile.TemporaryFile(mode="w+")  # SUMO's own reason, should it refuse
        self._proc = subprocess.Popen([os.path.join(sumo_home(), "bin", "sumo"), *options, "--remote-port", str(port)],
                                      stdout=subprocess.DEVNULL, stderr=self._stderr,
                                      env={**os.environ, "SUMO_HOME": sumo_home()})
        with contextlib.redirect_stdout(io.StringIO()):  # traci prints each retry while SUMO opens its port
            # up to 30 s for SUMO to load the network and open its port on a busy machine; a SUMO that exits on
            # an error is seen at once (proc)
            self.api = traci.connect(port, numRetries=1200, proc=self._proc, waitBetweenRetries=0.025)
        self._finalizer = weakref.finalize(self, TraciSession._shutdown, self.api, self._proc, self._stderr)

    def _reason(self) -> str:
        if self._stderr is None:
            return ""
        if self._proc is not None:
            try:
                self._proc.wait(timeout=5)  # SUMO exits on an error it reports
            except subprocess.TimeoutExpired:
                pass
        self._stderr.seek(0)
        return " ".join(self._stderr.read().split())[-1000:]

    @staticmethod
    def _shutdown(api, proc, stderr) -> None:
        try:
            api.close()
        except Exception:
            pass
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        if stderr is not None:
            stderr.close()

    def close(self) -> None:
        if self._finalizer is not None:
            self._finalizer()
        elif self._proc is not None and self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait()
        self.api, self._proc, self._stderr, self._finalizer = None, None, None, None


def open_session(env, backend: str, current: _Session | None) -> _Session:
    """The session ``env`` drives its next episode on: ``current`` while it is still usable; otherwise
    ``libsumo`` (refused while another open env holds it), ``traci``, or with ``auto`` libsumo where no
    other open env holds it, else TraCI."""
    if current is not None:  # an open env's libsumo session stays its own: another env's claim is refused
        return current
    holder = LibsumoSession.holder()
    if backend == "libsumo" or (backend == "auto" and holder in (None, env)):
        return LibsumoSession(env)
    return TraciSession()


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
