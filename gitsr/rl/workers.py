"""Envs in worker processes: libsumo runs one simulation per process, so parallel envs need their own."""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import traceback
from typing import Any

import numpy as np

__all__ = ["EnvWorkers", "EnvWorkerError", "MAX_ENVS_PER_CPU", "check_num_envs"]

log = logging.getLogger(__name__)

#: At most this many env workers per CPU core. The envs are stepped in lockstep and each worker is busy with
#: its SUMO step most of the time, so beyond a few per core they only queue for the CPU; each is also a
#: process of its own (about 600 MiB resident, measured: Python, gymnasium, torch, SUMO), so thousands
#: would exhaust memory long before they sped anything up.
MAX_ENVS_PER_CPU = 4


def _cpus() -> int:
    """CPU cores this process may run on (its affinity, which a container may limit, else the machine's)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


def check_num_envs(n: int) -> None:
    """Refuse more env workers than :data:`MAX_ENVS_PER_CPU` per CPU core, before any is started."""
    cpus = _cpus()
    if n > MAX_ENVS_PER_CPU * cpus:
        raise ValueError(f"num_envs={n} is more envs than this machine can run: at most {MAX_ENVS_PER_CPU} per CPU "
                         f"core ({MAX_ENVS_PER_CPU * cpus} on its {cpus}), since each is a worker process with its "
                         "own SUMO (about 600 MiB) and more than that only wait for the CPU")


class EnvWorkerError(RuntimeError):
    """An env raised inside its worker (the worker's traceback is in the message), or a worker kept dying."""


class _WorkerDied(Exception):
    """Worker gone (exit, kill, closed pipe) or silent past the timeout; ``why`` says which."""

    def __init__(self, why: str) -> None:
        super().__init__(why)
        self.why = why


def _serve(conn, env_id: str, env_kwargs: dict) -> None:
    """The worker: builds its env (SUMO starts on the first reset) and answers reset/step/close."""
    from gitsr.envs import make

    env = None
    try:
        env = make(env_id, **env_kwargs)
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            try:
                if cmd == "reset":
                    conn.send(("ok", env.reset(seed=arg)))
                elif cmd == "step":
                    conn.send(("ok", env.step(arg)))
                elif cmd == "close":
                    break
                else:
                    conn.send(("error", f"unknown command {cmd!r}"))
            except Exception:
                conn.send(("error", traceback.format_exc()))
    except (EOFError, KeyboardInterrupt):
        pass
    except Exception:
        try:
            conn.send(("error", traceback.format_exc()))
        except Exception:
            pass
    finally:
        if env is not None:
            env.close()
        conn.close()


class EnvWorkers:
    """``n`` envs of ``env_id``, each in a worker process, stepped in lockstep.

    Workers are started with ``spawn`` (a fresh interpreter: no forked torch thread pools, no
    inherited libsumo state). An exception inside an env is raised here as
    :class:`EnvWorkerError` with the worker's traceback. A worker that dies (a SUMO crash, a
    kill) or stops answering for ``timeout`` seconds, while starting or later, is restarted with a
    warning, up to ``max_restarts`` times in all (then :class:`EnvWorkerError`); its episode is lost
    and a fresh one must be started with :meth:`reset`. More than :data:`MAX_ENVS_PER_CPU` workers
    per CPU core are refused (:class:`ValueError`) before any is started.

    Args:
        env_id: a registered gymnasium id.
        env_kwargs: the env's arguments.
        n: number of workers.
        timeout: seconds to wait for one answer (default ``300``).
        max_restarts: restarts allowed over the workers' life (default ``10``).
    """

    def __init__(self, env_id: str, env_kwargs: dict[str, Any], n: int, timeout: float = 300.0,
                 max_restarts: int = 10) -> None:
        if n < 1:
            raise ValueError(f"n must be at least 1, got {n}")
        check_num_envs(n)
        self.env_id, self.env_kwargs, self.n = env_id, dict(env_kwargs), n
        self.timeout, self.max_restarts, self.restarts = timeout, max_restarts, 0
        self._ctx = mp.get_context("spawn")
        self._procs: list = [None] * n
        self._conns: list = [None] * n
        try:
            for i in range(n):
                self._start(i)
            for i in range(n):
                self._wait_ready(i)
        except BaseException:
            self.close()
            raise

    def _start(self, i: int) -> None:
        parent, child = self._ctx.Pipe()
        proc = self._ctx.Process(target=_serve, args=(child, self.env_id, self.env_kwargs), daemon=True,
                                 name=f"gitsr-env-{i}")
        proc.start()
        child.close()
        self._procs[i], self._conns[i] = proc, parent

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def _answer(self, i: int):
        """The answer of worker ``i``; raises :class:`_WorkerDied` if it is gone or silent."""
        conn, proc = self._conns[i], self._procs[i]
        try:
            if not conn.poll(self.timeout):
                raise TimeoutError(f"no answer in {self.timeout:.0f} s")
            status, payload = conn.recv()
        except (EOFError, OSError, TimeoutError) as exc:
            proc.join(timeout=1)
            raise _WorkerDied(f"exit code {proc.exitcode}" if proc.exitcode is not None else str(exc)) from None
        if status == "error":
            raise EnvWorkerError(f"env worker {i} ({self.env_id}) raised:\n{payload}")
        return payload

    def _receive(self, i: int):
        """The answer of worker ``i``; ``None`` if it died (it is then restarted)."""
        try:
            return self._answer(i)
        except _WorkerDied as died:
            self._restart(i, died.why)
            return None

    def _wait_ready(self, i: int) -> None:
        """Until worker ``i`` has built its env. One that dies first is replaced as one that dies later is,
        within the same ``max_restarts``; an env that refuses its arguments raises at once (no retry)."""
        while True:
            try:
                self._answer(i)
                return
            except _WorkerDied as died:
                self._replace(i, died.why, starting=True)

    def _replace(self, i: int, why: str, starting: bool = False) -> None:
        """Count a restart (:class:`EnvWorkerError` once ``max_restarts`` are used up) and start worker ``i`` anew."""
        self.restarts += 1
        what = "died while starting" if starting else "died"
        if self.restarts > self.max_restarts:
            raise EnvWorkerError(f"env worker {i} ({self.env_id}) {what} ({why}); {self.max_restarts} restarts "
                                 "used up, giving up")
        log.warning("env worker %d (%s) %s (%s): restarting it (restart %d of %d)%s", i, self.env_id, what, why,
                    self.restarts, self.max_restarts, "" if starting else "; its episode is lost")
        proc = self._procs[i]
        if proc.is_alive():
            proc.kill()
        proc.join(timeout=5)
        self._conns[i].close()
        self._start(i)

    def _restart(self, i: int, why: str) -> None:
        self._replace(i, why)
        self._wait_ready(i)

    def reset(self, i: int, seed: int) -> tuple[dict[str, np.ndarray], dict]:
        """Start a new episode on worker ``i`` (restarting it first if it has died)."""
        for _ in range(self.max_restarts + 1):
            try:
                self._conns[i].send(("reset", int(seed)))
            except (OSError, ValueError):
                self._restart(i, "its pipe is closed")
                continue
            result = self._receive(i)
            if result is not None:
                return result
        raise EnvWorkerError(f"env worker {i} could not start an episode")

    def step(self, actions: np.ndarray) -> list[tuple | None]:
        """Step every worker with its row of ``actions``; ``None`` for a worker that died (restarted)."""
        sent = []
        for i in range(self.n):
            try:
                self._conns[i].send(("step", actions[i]))
                sent.append(True)
            except (OSError, ValueError):
                sent.append(False)
        results = []
        for i in range(self.n):
            if sent[i]:
                results.append(self._receive(i))
            else:
                self._restart(i, "its pipe is closed")
                results.append(None)
        return results

    def close(self) -> None:
        for proc, conn in zip(self._procs, self._conns):
            if conn is not None:
                try:
                    conn.send(("close", None))
                except (OSError, ValueError):
                    pass
            if proc is not None:
                proc.join(timeout=10)
                if proc.is_alive():
                    proc.kill()
                    proc.join(timeout=5)
            if conn is not None:
                conn.close()
        self._procs, self._conns = [None] * self.n, [None] * self.n
