"""The Ray executor (``SOFTMPC_EXECUTOR=ray``): a job's fan-out work runs as Ray tasks; the job stays ours.

Design (docs/ray.md): the supervisor still starts one supervised, spawned process per job attempt, with its lease,
heartbeats, attempt fencing, cancel and crash handling unchanged. With ``executor=ray`` that process connects to
the Ray cluster as a driver and submits the kind's fan-out items (chunks of dataset runs) as Ray tasks, waits
for them, reports progress as they finish, and aggregates. Ray tasks return plain results to the job process;
only the job process (on the service's host) writes the database and the artifacts, so remote hosts never touch
the SQLite file. Consequences:

* cancel: SIGTERM raises :class:`~app.jobs.worker.JobCancelled` in the job process (in ``ray.wait`` or in a
  progress call); :func:`ray_map` then cancels the outstanding tasks (``force=True``) before it re-raises;
* a crashed Ray worker: Ray retries the task ``max_retries`` times (the kind's :data:`RESOURCES` policy); after
  that the task's error surfaces in the job process and the job is ``failed`` with that error. The job never
  stays ``running``: its own process keeps heartbeating while it waits, and if *it* dies, the supervisor's
  reaper/sweeper resolve it exactly as with the local executor;
* resources per kind are declared in :data:`RESOURCES` and passed to ``.options(num_cpus=, num_gpus=)``;
* a local Ray (no ``ray_address``) binds and talks on 127.0.0.1 only (:func:`connect`): its node address is the
  loopback address and the dashboard is off, so nothing of it listens beyond loopback. A cluster is reached only
  at an address configured explicitly (``SOFTMPC_RAY_ADDRESS``).
"""

from __future__ import annotations

import functools
import ipaddress
import logging
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from app.settings import Settings

log = logging.getLogger("softmpc.ray")

T = TypeVar("T")
R = TypeVar("R")

#: Declared resources and retry policy of one fan-out task, per job kind.
RESOURCES: dict[str, dict[str, float | int]] = {
    "dataset": {"num_cpus": 1, "num_gpus": 0, "max_retries": 1},
    "sweep": {"num_cpus": 1, "num_gpus": 0, "max_retries": 0},
    "experiment_batch": {"num_cpus": 1, "num_gpus": 0, "max_retries": 1},
}


class RayTaskFailed(RuntimeError):
    """A Ray task failed for good (its worker crashed more often than the retry policy allows, or it raised)."""


#: Ray reads this at import: when false, a node's own address is the loopback address, not the address of the
#: network interface (its name speaks of Windows and macOS, where that is the default; it means the same on Linux).
LOOPBACK_ENV = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
LOOPBACK = "127.0.0.1"


def is_loopback(address: str | None) -> bool:
    """Whether ``address`` (``host:port`` or a host; None: a local Ray) names this machine's loopback."""
    if not address:
        return True
    host = address.rsplit(":", 1)[0].strip("[]") if address.count(":") <= 1 or "]" in address else address
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


#: Ray's setting of its workers' niceness (its default: 15), read by the raylet from the environment.
WORKER_NICENESS_ENV = "RAY_worker_niceness"


def _loopback_only() -> None:
    """Make this process, and the Ray processes it starts (they inherit the environment), take 127.0.0.1 as the
    node's address: Ray resolves an explicit ``_node_ip_address="127.0.0.1"`` back to the interface address, and
    binds its servers (GCS, raylet, object manager, workers) to the node address."""
    os.environ[LOOPBACK_ENV] = "0"
    from ray._private import ray_constants

    ray_constants.ENABLE_RAY_CLUSTER = False  # in case Ray was imported before the variable was set


def connect(address: str | None, *, num_cpus: int | None = None) -> str:
    """Join the cluster at ``address`` (or start a local Ray with ``num_cpus``); returns the GCS address.

    Idempotent in one process. The Ray dashboard is not started (the service is the system of record). A local
    Ray, and a driver joining one at a loopback address, use 127.0.0.1 as the node's address: every Ray server
    binds there, so nothing listens beyond loopback unless a cluster's address is configured.
    """
    try:
        import ray
    except ImportError:
        raise RuntimeError("executor=ray needs Ray: pip install -e '.[ray]'") from None

    if not ray.is_initialized():
        if is_loopback(address):
            _loopback_only()
        # ray.init installs its own SIGTERM handler in a driver (sys.exit); the job's cancel handler must stay.
        main = threading.current_thread() is threading.main_thread()
        previous = signal.getsignal(signal.SIGTERM) if main else None
        if address:
            ray.init(address=address, include_dashboard=False, log_to_driver=True)
        else:
            # Ray renices its workers to 15 by default: beside any other load (a test, a training, stress-ng)
            # the fan-out's experiments then get ~2 % of a core. A local Ray's workers run at this process's
            # priority, as the service's own job processes do (set RAY_worker_niceness to override).
            os.environ.setdefault(WORKER_NICENESS_ENV, "0")
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
        if main and previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return str(ray.get_runtime_context().gcs_address)


def cluster_address(settings: Settings) -> str:
    """The address the job processes connect to: ``ray_address``, or a local Ray started in this process."""
    if settings.ray_address:
        return settings.ray_address
    return connect(None, num_cpus=settings.ray_num_cpus)


def cluster_cpus() -> int:
    import ray

    return max(1, int(ray.cluster_resources().get("CPU", 1)))


class DeferredSigterm:
    """While active, SIGTERM only sets a flag; :meth:`check` then hands it to the previous handler.

    A Python handler that raises (the job worker's cancel handler raises ``JobCancelled``) must not run inside
    Ray's C++ calls (``ray.wait`` then fails with a ``SystemError``); :meth:`check` re-delivers the signal at a
    point of our choosing, so the job is recorded ``cancelled`` as with the local executor.
    """

    def __init__(self) -> None:
        self.flag = threading.Event()
        self.active = threading.current_thread() is threading.main_thread()
        self.previous: Any = None

    def __enter__(self) -> DeferredSigterm:
        if self.active:
            self.previous = signal.getsignal(signal.SIGTERM)
            signal.signal(signal.SIGTERM, lambda _s, _f: self.flag.set())
        return self

    def check(self) -> None:
        if self.flag.is_set():
            self.flag.clear()
            self._restore()
            signal.raise_signal(signal.SIGTERM)  # the previous handler runs here, in plain Python

    def _restore(self) -> None:
        if self.active and self.previous is not None:
            signal.signal(signal.SIGTERM, self.previous)
            self.previous = None

    def __exit__(self, *exc: object) -> None:
        self._restore()


def _apply(fn: Callable[[Any], Any], x: Any) -> Any:
    """The one Ray remote function: ``fn`` (any picklable callable, e.g. a ``functools.partial``) applied."""
    return fn(x)


def ray_map(
    fn: Callable[[T], R],
    items: Sequence[T],
    *,
    kind: str = "dataset",
    on_done: Callable[[int, int], None] | None = None,
    poll_s: float = 0.5,
) -> list[R]:
    """``[fn(x) for x in items]`` as Ray tasks with the kind's resources; results in the order of ``items``.

    ``on_done(done, total)`` is called in this process as tasks finish and at least every ``poll_s`` (the job's
    progress callback goes here, so a cancel raises there). Whatever ends the wait early (a failed task, a
    cancel) cancels the outstanding tasks first.
    """
    import ray
    from ray.exceptions import RayError

    res = RESOURCES[kind]
    remote = ray.remote(_apply).options(  # type: ignore[call-overload]
        num_cpus=res["num_cpus"], num_gpus=res["num_gpus"], max_retries=int(res["max_retries"]),
        retry_exceptions=False, name=f"softmpc-{kind}",
    )  # fmt: skip
    refs = [remote.remote(fn, x) for x in items]
    index = {ref: i for i, ref in enumerate(refs)}
    out: dict[int, R] = {}
    pending = list(refs)
    try:
        with DeferredSigterm() as term:
            while pending:
                ready, pending = ray.wait(pending, num_returns=len(pending), timeout=poll_s)
                term.check()
                for ref in ready:
                    try:
                        out[index[ref]] = ray.get(ref)
                    except RayError as exc:
                        msg = f"Ray task {index[ref] + 1}/{len(refs)} of this {kind} job failed "
                        msg += f"(retry policy: {res['max_retries']} retries): {type(exc).__name__}: {exc}"
                        raise RayTaskFailed(msg[:1500]) from None
                if on_done is not None:
                    on_done(len(out), len(refs))
    except BaseException:
        for ref in pending:
            ray.cancel(ref, force=True)
        raise
    return [out[i] for i in range(len(refs))]


def fanout_engine(
    executor: str, address: str | None, kind: str, on_done: Callable[[int, int], None] | None = None
) -> tuple[Callable[[Callable[[Any], Any], list[Any]], list[Any]] | None, str]:
    """``(map_items, engine label)`` for a fan-out: with ``executor == "ray"``, :func:`ray_map` over Ray tasks of
    ``kind`` (joining ``address``, or a local Ray) reporting ``on_done``; else ``(None, "local ...")``, and the
    caller runs the items one after another."""
    if executor != "ray":
        return None, "local (one after another)"
    joined = connect(address)
    return functools.partial(ray_map, kind=kind, on_done=on_done), f"ray ({joined})"


def generate_dataset_job(ctx: Any) -> Any:
    """The dataset kind on Ray: runs split into chunks (param ``chunks``, default: the cluster's CPUs)."""
    from core.data.fanout import generate_fanout
    from core.progress import ProgressEvent

    p = ctx.params
    t0 = time.monotonic()
    address = connect(ctx.ray_address)
    chunks = int(p.get("chunks") or cluster_cpus())
    ctx.log.info("dataset on Ray at %s: %d run(s) in up to %d chunk(s)", address, int(p["runs"]), chunks)

    def on_done(done: int, total: int) -> None:
        frac = 0.9 * done / total
        elapsed = time.monotonic() - t0
        eta = elapsed * (total - done) / done if done else None
        ctx.progress(ProgressEvent(frac, f"{done}/{total} Ray chunk(s) done", eta, {"chunks_done": done}))

    def map_chunks(fn: Callable[[Any], Any], items: list[Any]) -> list[Any]:
        return ray_map(fn, items, kind="dataset", on_done=on_done)

    return generate_fanout(
        p["plant"],
        int(p["runs"]),
        float(p["duration_s"]),
        int(p["seed"]),
        chunks=chunks,
        map_chunks=map_chunks,
        engine=f"ray ({address})",
        signal=p.get("signal"),
        rig=p.get("rig"),
    )
