"""The one Ray Tune glue of every study (robustness, tune, multi-seed training).

- :func:`connect`: an embedded local Ray (this machine's CPUs) by default, or an existing
  cluster by ``address`` (``ray start --head`` / ``ray start --address``, docs/studies.md).
  An address nobody answers is a :class:`StudyError` within ``timeout_s`` (TCP probe, then
  ``ray.init`` on a watchdog thread), never a hang.
- :func:`run_grid`: one Ray Tune trial per job index (a grid search over the indices), each
  with ``cpus_per_trial`` CPUs, at most ``workers`` at once; results under ``out`` (Ray's
  ``storage_path``); ``resume=True`` continues a killed study with ``Tuner.restore`` (finished
  trials are never rerun). Workers receive plain dicts (``{"index": i, "common": {...}}``) and
  rebuild everything from them.
- :func:`prepare_dir`: the study directory's contract: ``out/study.json`` names the study's
  kind and configuration; a new study never overwrites one, ``--resume`` refuses a foreign or
  corrupt directory.

Every invocation appends its trial events (start, complete, error) to ``out/events.jsonl``,
with a session id: the audit trail of what ran where and what a resume reran.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import os
import socket
import sys
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from delta4_env.errors import Delta4Error

log = logging.getLogger(__name__)

STUDY_FILE = "study.json"
EVENTS_FILE = "events.jsonl"
FORMAT = 1
#: Seconds between Ray Tune's experiment-state snapshots (its default is 10 s). 0: one after
#: every step of Tune's loop, so a SIGKILLed driver loses no completed trial (measured: with
#: 1 s, the last second's completions were rerun on --resume).
CHECKPOINT_PERIOD_S = "0"


class StudyError(Delta4Error, ValueError):
    """A study cannot run: bad option, unreachable cluster, unusable study directory."""


# ---- the cluster ---------------------------------------------------------------------------
@dataclasses.dataclass
class Cluster:
    """The Ray this process talks to."""

    address: str | None  # None: the embedded local Ray
    cpus: int
    nodes: int
    started_here: bool  # ray.init() was called by connect() (disconnect() shuts it down)


def _probe(address: str, timeout_s: float) -> None:
    """Raise StudyError unless something accepts TCP connections at HOST:PORT."""
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise StudyError(f"--address {address!r}: expected HOST:PORT (e.g. 10.0.0.5:6379)")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or str(exc))
        raise StudyError(
            f"--address {address}: no Ray cluster answers ({reason}); start one with "
            f"'ray start --head --port {port}' or check the address"
        ) from None


def _quiet_ray() -> None:
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    os.environ.setdefault("TUNE_GLOBAL_CHECKPOINT_S", CHECKPOINT_PERIOD_S)
    os.environ.setdefault("RAY_AIR_NEW_OUTPUT", "0")
    os.environ.setdefault("TUNE_DISABLE_AUTO_CALLBACK_LOGGERS", "1")
    for name in ("ray", "ray.tune", "ray.train", "ray.air"):
        logging.getLogger(name).setLevel(logging.WARNING)
    # "Could not fetch metrics ...": results come from the trials' metrics, not result.json
    logging.getLogger("ray.tune.analysis.experiment_analysis").setLevel(logging.ERROR)


def connect(
    address: str | None = None, *, num_cpus: int | None = None, timeout_s: float | None = None
) -> Cluster:
    """Join ``address`` (HOST:PORT, or "auto"), or start an embedded local Ray.

    An already initialized Ray in this process is reused as it is. ``timeout_s`` (default 25 s,
    or $DELTA4_RAY_CONNECT_TIMEOUT_S) bounds the wait for a cluster that does not answer.
    """
    if timeout_s is None:
        timeout_s = float(os.environ.get("DELTA4_RAY_CONNECT_TIMEOUT_S", "25"))
    _quiet_ray()
    import ray

    if ray.is_initialized():
        return _describe(address, started_here=False)
    if address is None:
        cpus = num_cpus or os.cpu_count() or 1
        ray.init(
            address="local",  # always a new embedded Ray, never a cluster left by `ray start`
            num_cpus=cpus,
            include_dashboard=False,
            log_to_driver=False,
            logging_level=logging.WARNING,
            configure_logging=True,
        )
        return _describe(None, started_here=True)
    if address.startswith("ray://"):
        _probe(address.removeprefix("ray://"), min(5.0, timeout_s))
    elif address != "auto":
        _probe(address, min(5.0, timeout_s))
    box: dict[str, Any] = {}

    def join() -> None:
        try:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
            box["ok"] = True
        except Exception as exc:  # reported below, in the caller's thread
            box["error"] = exc

    t = threading.Thread(target=join, name="delta4-ray-connect", daemon=True)
    t.start()
    t.join(timeout_s)
    if t.is_alive():
        raise StudyError(
            f"--address {address}: something answers but no Ray cluster joined within "
            f"{timeout_s:g} s (a Ray head's port? the same Ray version? with token auth: "
            "RAY_AUTH_MODE=token and the cluster's ~/.ray/auth_token)"
        )
    if "error" in box:
        first = str(box["error"]).strip().splitlines()[0] if str(box["error"]).strip() else ""
        raise StudyError(f"--address {address}: cannot join the Ray cluster: {first}")
    return _describe(address, started_here=True)


def _describe(address: str | None, started_here: bool) -> Cluster:
    import ray

    nodes = [n for n in ray.nodes() if n.get("Alive")]
    cpus = int(sum(n.get("Resources", {}).get("CPU", 0) for n in nodes))
    return Cluster(address, max(cpus, 1), len(nodes), started_here)


def disconnect(cluster: Cluster) -> None:
    """Shut Ray down if :func:`connect` started (or joined) it here."""
    if cluster.started_here:
        import ray

        ray.shutdown()


# ---- the study directory -------------------------------------------------------------------
def check_dir(out: str | Path, kind: str, resume: bool) -> dict[str, Any] | None:
    """Refuse an unusable study directory before anything starts: a new study where one is
    (nothing is overwritten), or ``resume`` of no, a foreign or a corrupt study. Returns the
    stored study document on resume."""
    out = Path(out)
    path = out / STUDY_FILE
    if not resume:
        if path.exists() or (out / kind).exists():
            raise StudyError(
                f"--out {out} already holds a study: pass --resume to continue it or choose "
                "another --out"
            )
        return None
    if not path.exists():
        raise StudyError(f"--resume: {path} not found: {out} holds no study to continue")
    try:
        doc = json.loads(path.read_text())
        stored_kind, stored = doc["kind"], doc["config"]
        if not isinstance(stored, dict):
            raise TypeError("config is not a mapping")
    except (ValueError, KeyError, TypeError) as exc:
        raise StudyError(f"--resume: {path} is corrupt ({exc})") from None
    if stored_kind != kind:
        raise StudyError(
            f"--resume: {out} holds a {stored_kind!r} study, not a {kind!r} one (foreign directory)"
        )
    from ray import tune

    if not tune.Tuner.can_restore(str((out / kind).resolve())):
        raise StudyError(f"--resume: {out / kind} holds no restorable Ray Tune state (corrupt)")
    return doc


def prepare_dir(out: str | Path, kind: str, config: dict[str, Any], resume: bool) -> dict:
    """:func:`check_dir`, then: a new study writes ``out/study.json``; a resumed one returns
    the stored configuration, which must agree with ``config`` on every key both hold (None in
    ``config``: not given)."""
    out = Path(out)
    doc = check_dir(out, kind, resume)
    if doc is None:
        out.mkdir(parents=True, exist_ok=True)
        doc = {"format": FORMAT, "kind": kind, "config": config, "created": time.time()}
        (out / STUDY_FILE).write_text(json.dumps(doc, indent=2) + "\n")
        return config
    stored = doc["config"]
    for key, value in config.items():
        if key in stored and stored[key] != value and value is not None:
            raise StudyError(
                f"--resume: {key} = {value!r} differs from the study in {out} ({stored[key]!r})"
            )
    return stored


# ---- progress and events ---------------------------------------------------------------------
def _fmt(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "--:--"
    s = round(seconds)
    return (
        f"{s // 3600:d}:{s // 60 % 60:02d}:{s % 60:02d}"
        if s >= 3600
        else f"{s // 60:02d}:{s % 60:02d}"
    )


def _callbacks(
    kind: str,
    total: int,
    out: Path,
    progress: bool,
    ran: set[int],
    record: Path | None = None,
    done_before: int = 0,
) -> list[Any]:
    from ray.tune import Callback

    session = uuid.uuid4().hex[:12]

    class Events(Callback):
        """Trial start/complete/error lines in out/events.jsonl, and the progress line."""

        def setup(self, **info: Any) -> None:  # also called after Tuner.restore
            self.t0 = time.time()
            self.done_here = 0
            self.done = 0

        def _write(self, event: str, trial: Any, **extra: Any) -> None:
            row = {
                "t": time.time(),
                "session": session,
                "event": event,
                "trial_id": trial.trial_id,
                "index": trial.config.get("index"),
                **extra,
            }
            with open(out / EVENTS_FILE, "a") as fh:
                fh.write(json.dumps(row) + "\n")

        def on_trial_start(self, iteration: int, trials: list, trial: Any, **info: Any) -> None:
            self._write("start", trial)

        def on_trial_complete(self, iteration: int, trials: list, trial: Any, **info: Any):
            r = trial.last_result or {}
            if record is not None:
                _append_result(record, int(trial.config["index"]), r)
            self._write("complete", trial, node_id=r.get("node_id"), attempt=r.get("attempt"))
            ran.add(int(trial.config.get("index", len(ran))))
            self._progress(trials, trial)

        def on_trial_error(self, iteration: int, trials: list, trial: Any, **info: Any):
            self._write("error", trial)
            self._progress(trials, trial)

        def _progress(self, trials: list, current: Any) -> None:
            ended = ("TERMINATED", "ERROR")
            done = (
                done_before + 1 + sum(1 for t in trials if t is not current and t.status in ended)
            )
            self.done_here += 1
            elapsed = time.time() - self.t0
            rate = self.done_here / elapsed if elapsed > 0 else 0.0
            eta = (total - done) / rate if rate > 0 else math.inf
            if progress:
                print(
                    f"delta4 {kind}: {done}/{total} trials done, {_fmt(elapsed)} elapsed, "
                    f"ETA {_fmt(eta)}",
                    file=sys.stderr,
                    flush=True,
                )

    from ray.tune.logger import JsonLoggerCallback

    return [Events(), JsonLoggerCallback()]


# ---- running a grid of jobs ------------------------------------------------------------------
def _trial_name(trial: Any) -> str:
    index = trial.config.get("index")
    return f"trial_{int(index):05d}" if index is not None else f"trial_{trial.trial_id}"


def trial_context() -> dict[str, Any]:
    """Where a trial runs: node id, host, pid, a fresh attempt id (for the audit trail)."""
    import ray

    ctx = ray.get_runtime_context()
    return {
        "node_id": ctx.get_node_id(),
        "host": socket.gethostname(),
        "pid": os.getpid(),
        "attempt": uuid.uuid4().hex[:12],
    }


@dataclasses.dataclass
class GridResult:
    """What :func:`run_grid` returns: each finished trial's metrics, by job index."""

    metrics: dict[int, dict[str, Any]]
    total: int
    wall_s: float
    errors: list[str]
    ran_here: set[int] = dataclasses.field(default_factory=set)  # trials this call completed
    configs: dict[int, dict[str, Any]] = dataclasses.field(default_factory=dict)

    @property
    def missing(self) -> list[int]:
        return [i for i in range(self.total) if i not in self.metrics]


def run_grid(
    kind: str,
    trainable: Callable[[dict[str, Any]], dict[str, Any]],
    n_jobs: int,
    common: dict[str, Any],
    out: str | Path,
    *,
    workers: int | None = None,
    cpus_per_trial: float = 1.0,
    resume: bool = False,
    progress: bool = True,
) -> GridResult:
    """Run ``trainable({"index": i, "common": common})`` for i in 0..n_jobs-1 as Ray Tune trials
    (Ray must be connected, see :func:`connect`). ``trainable`` must be a module-level function
    (workers import it by name) returning a dict of metrics.

    Each finished trial's metrics are appended to ``out/KIND.results.jsonl`` as it completes
    (one line, flushed and fsynced; a line cut by a crash is ignored). ``resume`` reads that
    file and runs the missing indices as a new Tune experiment (``KIND-resume-N``), never
    ``Tuner.restore``: a grid's restored search state can leave Tune waiting for trials it will
    never create (seen with Ray 2.60 after a SIGKILL), and a trial the killed driver finished
    is never run again."""
    from ray import tune

    out = Path(out).resolve()
    record = out / f"{kind}{RESULTS_SUFFIX}"
    done = read_results(record) if resume else {}
    if not resume:
        record.unlink(missing_ok=True)
    todo = [i for i in range(n_jobs) if i not in done]
    t0 = time.perf_counter()
    metrics: dict[int, dict[str, Any]] = dict(done)
    ran: set[int] = set()
    errors: list[str] = []
    if todo:
        sessions = sum(1 for p in out.glob(f"{kind}-resume-*") if p.is_dir())
        experiment = f"{kind}-resume-{sessions + 1}" if done or resume else kind
        space = {"index": tune.grid_search(todo), "common": common}
        run = run_trials(
            kind, trainable, space, n_jobs, out, workers=workers, cpus_per_trial=cpus_per_trial,
            progress=progress, experiment=experiment, record=record, done_before=len(done),
        )  # fmt: skip
        metrics.update(run.metrics)
        ran, errors = run.ran_here, run.errors
    configs = {i: {"index": i} for i in metrics}
    return GridResult(metrics, n_jobs, time.perf_counter() - t0, errors, ran, configs)


RESULTS_SUFFIX = ".results.jsonl"


def _append_result(path: Path, index: int, metrics: dict[str, Any]) -> None:
    """One finished trial's line of ``path`` (whole or absent after a crash: a cut line is
    ignored by :func:`read_results`)."""
    line = json.dumps({"index": index, "metrics": metrics}, default=str) + "\n"
    with open(path, "a") as fh:
        fh.write(line)
        fh.flush()
        os.fsync(fh.fileno())


def read_results(path: Path) -> dict[int, dict[str, Any]]:
    """Index -> metrics of the finished trials recorded in ``path`` (none if it is absent)."""
    done: dict[int, dict[str, Any]] = {}
    if not path.exists():
        return done
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            done[int(row["index"])] = dict(row["metrics"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            continue  # the line a crash cut short
    return done


def run_trials(
    kind: str,
    trainable: Callable[[dict[str, Any]], dict[str, Any]],
    param_space: dict[str, Any],
    total: int,
    out: str | Path,
    *,
    workers: int | None = None,
    cpus_per_trial: float = 1.0,
    resume: bool = False,
    progress: bool = True,
    search_alg: Any = None,
    metric: str | None = None,
    mode: str | None = None,
    num_samples: int = 1,
    experiment: str | None = None,
    record: Path | None = None,
    done_before: int = 0,
) -> GridResult:
    """The Tuner behind :func:`run_grid` and the gain search (``search_alg``, ``num_samples``
    trials). Metrics are keyed by the config's ``index`` (a grid) or by trial order."""
    from ray import tune

    out = Path(out).resolve()
    name = experiment or kind
    path = out / name
    t0 = time.perf_counter()
    resources = tune.with_resources(trainable, {"cpu": cpus_per_trial})
    ran: set[int] = set()
    if resume:
        try:
            # the param space again: a grid generated lazily (more trials than Tune creates at
            # once) otherwise restores trials without their configuration (ray 2.60)
            tuner = tune.Tuner.restore(
                str(path), trainable=resources, resume_errored=True, param_space=param_space
            )
        except Exception as exc:
            raise StudyError(f"--resume: cannot restore {path}: {exc}") from None
        # callbacks are restored with the run config: re-create them for this session
        tuner._local_tuner.get_run_config().callbacks = _callbacks(
            kind, total, out, progress, ran, record, done_before
        )
    else:
        tuner = tune.Tuner(
            resources,
            param_space=param_space,
            tune_config=tune.TuneConfig(
                max_concurrent_trials=workers,
                reuse_actors=True,
                search_alg=search_alg,
                metric=metric,
                mode=mode,
                num_samples=num_samples,
                trial_name_creator=_trial_name,
                trial_dirname_creator=_trial_name,
            ),
            run_config=tune.RunConfig(
                name=name,
                storage_path=str(out),
                verbose=0,
                callbacks=_callbacks(kind, total, out, progress, ran, record, done_before),
                failure_config=tune.FailureConfig(max_failures=0),
                log_to_file=False,
            ),
        )
    grid = tuner.fit()
    metrics: dict[int, dict[str, Any]] = {}
    configs: dict[int, dict[str, Any]] = {}
    errors: list[str] = []
    for position, result in enumerate(grid):
        if result.error is not None:
            text = str(result.error).strip().splitlines()
            errors.append(text[-1] if text else type(result.error).__name__)
            continue
        m = dict(result.metrics or {})
        index = (result.config or {}).get("index", position)
        if m:
            metrics[int(index)] = m
            configs[int(index)] = dict(result.config or {})
    return GridResult(metrics, total, time.perf_counter() - t0, errors, ran, configs)


@contextlib.contextmanager
def session(address: str | None, num_cpus: int | None = None):
    """``with session(address) as cluster:`` connect, and disconnect afterwards."""
    cluster = connect(address, num_cpus=num_cpus)
    try:
        yield cluster
    finally:
        disconnect(cluster)


@contextlib.contextmanager
def study_session(out: str | Path, kind: str, resume: bool, address: str | None):
    """``with study_session(out, KIND, resume, address) as cluster:`` the study directory
    checked (:func:`check_dir`) before Ray starts, then :func:`session`."""
    check_dir(out, kind, resume)
    with session(address) as cluster:
        yield cluster


def prepare(
    out: str | Path, kind: str, config: dict[str, Any], resume: bool, cluster: Cluster
) -> dict[str, Any]:
    """:func:`prepare_dir`; on a local cluster the numba caches warmed once in the driver."""
    stored = prepare_dir(out, kind, config, resume)
    if cluster.address is None:
        warm_caches()
    return stored


def check_workers(workers: int | None) -> int | None:
    """``--workers``: None or an integer >= 1."""
    if workers is None:
        return None
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise StudyError(f"--workers must be an integer >= 1, got {workers!r}")
    return workers


def check_payload(payload: float | None) -> float | None:
    """``--payload``: None, or a tool mass in [0, 5] kg."""
    if payload is None:
        return None
    from delta4_env.checks import check_number

    return check_number(payload, "--payload", 0.0, 5.0, unit="kg", error=StudyError)


def check_backend(spec: str) -> str:
    """A registered *simulated* backend: a study cannot place a real robot a thousand times."""
    from delta4_env.backends.registry import backend_class

    try:
        cls = backend_class(spec)
    except ValueError as exc:
        raise StudyError(f"--backend: {exc}") from None
    if not getattr(cls, "simulated", True):
        raise StudyError(f"--backend {spec}: studies run on simulated backends only")
    return spec


def warm_caches() -> None:
    """Compile/load every numba kernel once in the driver, so that workers on this machine
    find warm caches instead of compiling concurrently."""
    from delta4_env._kernels import warm_up

    warm_up()
    with contextlib.suppress(ImportError):
        from delta4_env.app.episodes import batched

        batched.warm_up()
