"""``gitsr`` commands for the tests, each in a process of its own, without paying the imports each time.

Starting ``python -m gitsr.cli`` costs about 6 s of imports (torch, Lightning, PyG, jsonargparse) before the
command does anything: most of a failing ``gitsr fit``'s 7 s. Here one server process per test worker imports
them once, then forks a child per command: the child takes the command's working folder, environment and
arguments, runs the console entry point (``gitsr.cli.main`` on ``sys.argv``) with its output in files, and
exits through the normal interpreter shutdown (atexit handlers: W&B's finish). Each command is still its own
process (libsumo's one simulation, ``WANDB_MODE`` set by a logger, signals, the exit code); what it shares with
the others is only the imported, unused modules. Tests of a fresh interpreter itself (an installed wheel,
import-time behaviour) start ``python -m gitsr.cli`` as before.
"""

from __future__ import annotations

import atexit
import json
import os
import subprocess
import sys
import threading

__all__ = ["gitsr"]

SERVER = r'''
import json, os, select, signal, sys, tempfile, time, traceback
import torch, lightning, torch_geometric, jsonargparse  # noqa: F401 - the imports every command pays
import gitsr.cli, gitsr.envs, gitsr.rl, gitsr.models, gitsr.encoders  # noqa: F401

def child(req, out, err):
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    # what a fresh interpreter takes from PYTHONPATH (after the working folder, as python -m puts it first)
    for i, entry in enumerate(p for p in req["env"].get("PYTHONPATH", "").split(os.pathsep) if p):
        if entry not in sys.path:
            sys.path.insert(1 + i, entry)
    os.dup2(out, 1)
    os.dup2(err, 2)
    sys.argv = [gitsr.cli.__file__, *req["args"]]  # as python -m gitsr.cli has it
    code = 0
    try:
        gitsr.cli.main()
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int | None):
            print(exc.code, file=sys.stderr)
    except BaseException:
        traceback.print_exc()
        code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)  # through atexit: what a plain `python -m gitsr.cli` does at its end

for line in sys.stdin:
    req = json.loads(line)
    out, err = tempfile.TemporaryFile(), tempfile.TemporaryFile()
    pid = os.fork()
    if pid == 0:
        sys.stdin.close()
        child(req, out.fileno(), err.fileno())
    deadline = time.time() + req["timeout"]
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            break
        if time.time() > deadline:
            os.kill(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
            break
        time.sleep(0.05)
    code = os.waitstatus_to_exitcode(status)
    texts = []
    for f in (out, err):
        f.seek(0)
        texts.append(f.read().decode(errors="replace"))
        f.close()
    sys.stdout.write(json.dumps({"returncode": code, "stdout": texts[0], "stderr": texts[1]}) + "\n")
    sys.stdout.flush()
'''

_server: subprocess.Popen | None = None
_lock = threading.Lock()


@atexit.register
def _stop() -> None:
    """The server ends when its input does."""
    if _server is not None and _server.poll() is None:
        assert _server.stdin is not None and _server.stdout is not None
        _server.stdin.close()
        _server.wait(timeout=60)
        _server.stdout.close()


def _start() -> subprocess.Popen:
    global _server
    if _server is None or _server.poll() is not None:
        _server = subprocess.Popen([sys.executable, "-c", SERVER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                   text=True, bufsize=1, cwd=os.getcwd())
    return _server


def gitsr(*args: str, cwd=None, env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m gitsr.cli *args`` as a process of its own (forked from the server), in ``cwd`` (default this
    process's), with ``env`` (default this process's environment): its exit code and output, as
    ``subprocess.run(..., capture_output=True, text=True)`` gives them."""
    request = {"args": [str(a) for a in args], "cwd": str(cwd or os.getcwd()),
               "env": dict(os.environ if env is None else env), "timeout": timeout}
    with _lock:
        server = _start()
        assert server.stdin is not None and server.stdout is not None
        server.stdin.write(json.dumps(request) + "\n")
        line = server.stdout.readline()
    if not line:
        raise RuntimeError(f"the gitsr test server ended (exit code {server.poll()})")
    reply = json.loads(line)
    return subprocess.CompletedProcess(["gitsr", *request["args"]], reply["returncode"], reply["stdout"],
                                       reply["stderr"])
