"""Ray as the engine of independent tasks: a session (`ray_session`) and a bounded stream of tasks whose
results come back as they finish (`run_tasks`).

A task whose worker process dies (killed, out of memory, its machine gone) is run again by Ray up to
`max_retries` times; an exception the task raises is not retried (it would raise again) and ends the stream
with that exception. When the stream ends early, by an exception or because the caller stops reading, the
tasks still queued or running are cancelled, and a local session started here is shut down with its worker
processes: no task outlives the command. A local session also starts a watchdog (`reefmap.cluster.reaper`) that
kills Ray's processes if the command itself is killed.
"""

from __future__ import annotations

import contextlib
import logging
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from reefmap.cluster.reach import auth_hint, unreachable_reason
from reefmap.cluster.reaper import start_reaper

__all__ = ["RAY_EXTRA_HINT", "ray_session", "run_tasks"]

logger = logging.getLogger(__name__)

RAY_EXTRA_HINT = 'pip install "reefmap[ray]"'


def _ray():
    try:
        import ray
    except ImportError:
        raise ValueError(f"--ray: Ray is not installed ({RAY_EXTRA_HINT})") from None
    return ray


@contextlib.contextmanager
def ray_session(address: str, num_cpus: int | None = None) -> Iterator[dict[str, float]]:
    """Connect to a Ray cluster for the block, or start a local one.

    Args:
        address: "local" (a new Ray started here with `num_cpus`, default all cores, and shut down at the end,
            even where another runs on this machine),
            "auto" (the cluster this machine joined with `ray start`) or a head's "HOST:PORT" / "ray://HOST:PORT".
        num_cpus: CPUs of a local session.

    Yields:
        The cluster's resources (`ray.cluster_resources()`, e.g. {"CPU": 2.0, ...}).

    Raises:
        ValueError: Ray not installed, an empty address, or a cluster that cannot be reached (one line; an
            address where nothing answers within `reach.PROBE_TIMEOUT_S` at once, not after Ray's retries).
    """
    ray = _ray()
    if not address:
        raise ValueError("--ray: give an address (HOST:PORT, auto) or local")
    if ray.is_initialized():
        yield ray.cluster_resources()
        return
    if address != "local" and (reason := unreachable_reason(_bootstrap_address(address))) is not None:
        raise ValueError(f"--ray {address}: cannot reach the cluster: {reason}")
    options: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
    reaper = None
    try:
        if address == "local":
            reaper = start_reaper()
            ray.init(address="local", num_cpus=num_cpus or os.cpu_count() or 1, **options)
        else:
            ray.init(address=address, **options)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        _stop(reaper)
        reason = str(exc).splitlines()[0] + auth_hint(address)
        raise ValueError(f"--ray {address}: cannot reach the cluster: {reason}") from None
    try:
        yield ray.cluster_resources()
    finally:
        ray.shutdown()
        _stop(reaper)


def _bootstrap_address(address: str) -> str:
    """The HOST:PORT Ray connects to for `address`, as Ray itself reads it (its private lookup; the address
    unchanged where that fails): for "auto" RAY_ADDRESS or the last cluster started on this machine, and this
    machine's own address in place of localhost (where a head listens). A Ray client's ray:// address is its own."""
    if address.startswith("ray://"):
        return address
    try:
        from ray._private.services import canonicalize_bootstrap_address

        return canonicalize_bootstrap_address(address) or address
    except Exception:  # no cluster recorded, or another Ray: ray.init says why
        return address


def _stop(reaper) -> None:
    if reaper is not None:
        reaper.terminate()
        reaper.wait()


def run_tasks(
    function: Callable[[Any], Any],
    items: Iterable[Any],
    *,
    num_cpus: float = 1.0,
    max_retries: int = 3,
    max_in_flight: int | None = None,
) -> Iterator[tuple[int, Any]]:
    """Run `function(item)` as a Ray task for every item; yield (the item's index, its result) as each finishes.

    At most `max_in_flight` tasks are queued at once (default: twice the cluster's CPUs), so that a long stream
    does not fill the object store with results the caller has not read yet.

    Args:
        function: a module-level function (the workers import it by name).
        items: its arguments, one task each.
        num_cpus: CPUs a task reserves.
        max_retries: runs of a task whose worker died, after the first.
        max_in_flight: tasks submitted and not yet read.

    Raises:
        Whatever a task raised (the first to fail, once it is read), ray.exceptions.WorkerCrashedError once a
        task's retries are spent. Needs an open `ray_session`.
    """
    ray = _ray()
    remote = ray.remote(num_cpus=num_cpus, max_retries=max_retries, retry_exceptions=False)(function)
    limit = max_in_flight or max(1, int(2 * ray.cluster_resources().get("CPU", 1)))
    queue = iter(enumerate(items))
    pending: dict[Any, int] = {}
    try:
        for index, item in queue:
            pending[remote.remote(item)] = index
            if len(pending) >= limit:
                break
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            index = pending.pop(ref)
            try:
                result = ray.get(ref)
            except ray.exceptions.RayTaskError as exc:
                raise exc.as_instanceof_cause() from None
            for next_index, item in queue:
                pending[remote.remote(item)] = next_index
                break
            yield index, result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
