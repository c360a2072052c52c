"""The runner of ``tests/test_bad_inputs.py``: ``delta4 ARGV`` in a forked child with a timeout.

Spawning a fresh interpreter per case costs ~1 s of imports (torch, pybullet, numba caches);
a sweep of ~200 cases would take minutes. A *server* process imports everything once, then
forks one child per case: the child changes into the case's directory, points fds 1 and 2 at
files and calls :func:`delta4_env.cli.main.main` exactly as the ``delta4`` script does (an
uncaught exception prints its traceback and exits 1, like the interpreter). The parent kills
the child's process group at the time bound (SIGTERM, then SIGKILL after 1 s: a child that
ignores SIGTERM is recorded as such).

Protocol: one JSON request per stdin line ``{"argv", "cwd", "timeout", "marker", "pty"}``, one
JSON reply per stdout line ``{"rc", "stdout", "stderr", "elapsed", "timed_out",
"marker_seen", "ignored_sigterm"}``. ``marker``: a stdout text that means "accepted and
serving" (``delta4 hil`` prints ``device: PATH`` and serves until killed). ``pty``: open a
pseudo-terminal nobody answers and substitute its path for ``{PTY}`` in ``argv`` (a dead
serial port).

Run as a script: ``python tests/bad_inputs_runner.py --serve``.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import traceback


def _preload() -> None:
    """Import what the commands import, so that each forked case starts warm."""
    import gymnasium  # noqa: F401
    import pybullet  # noqa: F401
    import stable_baselines3  # noqa: F401
    import torch  # noqa: F401

    import agents.training  # noqa: F401
    import baselines  # noqa: F401
    import delta4_env.env
    from delta4_env._kernels import warm_up
    from delta4_env.cli.main import build_parser

    build_parser()  # every subcommand module
    warm_up()
    try:  # the studies (robustness, tune) import Ray Tune and Optuna: seconds each time
        import optuna  # noqa: F401
        import ray.tune  # noqa: F401
        from ray.tune.search.optuna import OptunaSearch  # noqa: F401

        import delta4_env.app.studies.robustness
        import delta4_env.app.studies.tune  # noqa: F401
    except ImportError:  # the studies extra is not installed
        pass


def _child(argv: list[str], cwd: str, out: str, err: str) -> None:
    rc = 1
    try:
        os.setpgid(0, 0)
        for s in (signal.SIGTERM, signal.SIGINT):
            signal.signal(s, signal.SIG_DFL)
        os.chdir(cwd)
        sys.path.insert(0, cwd)
        for fd, path in ((1, out), (2, err)):
            f = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.dup2(f, fd)
            os.close(f)
        sys.argv = ["delta4", *argv]
        from delta4_env.cli.main import main

        try:
            rc = int(main(argv) or 0)
        except SystemExit as exc:
            if isinstance(exc.code, int) or exc.code is None:
                rc = exc.code or 0
            else:
                print(exc.code, file=sys.stderr)
                rc = 1
        except BaseException:  # what the interpreter does with an uncaught exception
            traceback.print_exc()
            rc = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(rc)


def _read(path: str) -> str:
    try:
        with open(path, errors="replace") as fh:
            return fh.read()
    except FileNotFoundError:
        return ""


def _kill(pid: int) -> bool:
    """SIGTERM the case's process group, SIGKILL after 1 s; True if SIGTERM was ignored."""
    try:
        os.killpg(pid, signal.SIGTERM)
    except ProcessLookupError:
        return False
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if done:
            return False
        time.sleep(0.01)
    try:
        os.killpg(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    os.waitpid(pid, 0)
    return True


def run_case(request: dict) -> dict:
    cwd = request["cwd"]
    argv = list(request["argv"])
    master = None
    if request.get("pty"):
        master, slave = os.openpty()
        name = os.ttyname(slave)
        argv = [a.replace("{PTY}", name) for a in argv]
    out, err = os.path.join(cwd, ".case_stdout"), os.path.join(cwd, ".case_stderr")
    start = time.monotonic()
    pid = os.fork()
    if pid == 0:
        _child(argv, cwd, out, err)
    rc, timed_out, marker_seen, ignored = None, False, False, False
    marker = request.get("marker")
    deadline = start + float(request["timeout"])
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            rc = os.waitstatus_to_exitcode(status)
            break
        if marker and marker in _read(out):
            marker_seen = True
            ignored = _kill(pid)
            break
        if time.monotonic() > deadline:
            timed_out = True
            ignored = _kill(pid)
            break
        time.sleep(0.005)
    try:
        os.killpg(pid, signal.SIGKILL)  # grandchildren (process pools) of a finished case
    except (ProcessLookupError, PermissionError):
        pass
    elapsed = time.monotonic() - start
    if master is not None:
        os.close(master)
        os.close(slave)
    reply = {
        "rc": rc,
        "stdout": _read(out),
        "stderr": _read(err),
        "elapsed": elapsed,
        "timed_out": timed_out,
        "marker_seen": marker_seen,
        "ignored_sigterm": ignored,
    }
    for path in (out, err):
        if os.path.exists(path):
            os.unlink(path)
    return reply


def serve() -> None:
    _preload()
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        print(json.dumps(run_case(json.loads(line))), flush=True)


if __name__ == "__main__":
    if sys.argv[1:] == ["--serve"]:
        serve()
    else:
        sys.exit("usage: python tests/bad_inputs_runner.py --serve")
