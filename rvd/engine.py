"""The distributed engine: Ray, from one process on this machine to a cluster (docs/generation.md).

Commands that make or read many drives (``rvd generate``, ``rvd label`` with several drives,
``rvd run --seeds``) hand their units of work to :class:`Engine`, which runs each in a Ray worker
process: one simulator and one renderer per process (libsumo allows one simulation per process; the
renderer holds EGL contexts), and Ray, not this module, starts, places and restarts the processes.

* No address (the embedded default): a local Ray instance is started with ``workers`` CPUs (default:
  the machine's cores), every listening socket of it (GCS, raylet, object manager, workers, the runtime-env
  agent, the driver) on 127.0.0.1, no dashboard, and shut down when the engine closes (its autoscaler monitor
  killed first: :func:`_stop_autoscaler_monitor`). ``ray.init``
  rewrites a loopback ``_node_ip_address`` to the machine's own address, and its servers then listen on
  every interface; Ray's single-machine switch (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, meant for
  laptops, honoured on Linux too), turned off while the instance starts, keeps the node's address on
  loopback, and Ray's servers bind to the node's address when it is loopback (:func:`_single_machine_ray`).
* ``address="auto"`` or ``"HOST:PORT"``: the engine joins that cluster (a ``ray://`` Ray Client address is
  refused: the client needs ``ray[client]``, which rvd does not install)
  (started with ``ray start --head`` / ``ray start --address``) and only disconnects at the end;
  ``workers`` then caps how many units run at once (default: the cluster's CPUs).
* Ray already initialised in this process (a test session's shared instance): it is used as it is
  and left running.

:meth:`Engine.map_unordered` runs one remote function over many units with at most ``workers`` in
flight, and yields each unit's :class:`Outcome` as it finishes. A unit whose worker process dies
(killed, out of memory) is retried by Ray up to ``retries`` times; an exception raised by the unit
itself is not retried (it would fail again) and comes back as the outcome's one-line ``error``. On
Ctrl-C every unit still running is cancelled (its worker process is killed) before the interrupt
goes on, so nothing is left running; a Ctrl-C while Ray starts or shuts down waits for it to finish
(:func:`rvd.interrupts.deferred`), and one that a finaliser swallowed is raised again at the next unit
(:func:`rvd.interrupts.check`).
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from rvd import interrupts
from rvd.errors import UserError

#: Attempts after the first for a unit whose worker process died.
DEFAULT_RETRIES = 2
LOOPBACK = "127.0.0.1"
#: Ray's switch for clusters on Windows and macOS; "0" keeps a local node's address on loopback.
_SINGLE_MACHINE_SWITCH = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"


@dataclass(frozen=True)
class Outcome:
    """What became of one unit: its ``key``, the function's ``value`` or a one-line ``error``,
    and the wall-clock seconds from submission to completion (queueing included)."""

    key: str
    value: Any = None
    error: str | None = None
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.error is None


def parse_workers(text: str | int | None) -> int | None:
    """``--workers``: a positive integer, or None for the default."""
    if text is None:
        return None
    try:
        n = int(text)
    except (TypeError, ValueError):
        raise UserError(f"--workers: must be a positive integer, got {text!r}") from None
    if n < 1:
        raise UserError(f"--workers: must be a positive integer, got {n}")
    return n


def _is_loopback(address: str) -> bool:
    host = address.split("://", 1)[-1].rsplit(":", 1)[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


@contextmanager
def _single_machine_ray() -> Iterator[None]:
    """Ray's single-machine mode while a local instance starts: its node address stays 127.0.0.1.

    ``ray._private.ray_constants.ENABLE_RAY_CLUSTER`` (read from ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``
    when Ray is imported) decides whether ``ray.init`` replaces a loopback node address by the machine's
    own; it is read again at each call, so setting it here also covers a process that imported Ray
    before the variable was set. Restored afterwards (a later ``--address`` join is unaffected).
    """
    from ray._private import ray_constants

    before = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = before


def _stop_autoscaler_monitor() -> None:
    """Kill the local instance's autoscaler monitor (SIGKILL) before ``ray.shutdown``.

    A local instance has nothing to autoscale, and its monitor holds no state; but it does not exit within
    the second that ``ray.shutdown`` gives it after a SIGTERM, so the shutdown waited that second and then
    killed it anyway (1.0 of a shutdown's 1.4 s; docs/generation.md, "Measured"). Private Ray API: where it
    is not there (another Ray), the shutdown does what it did."""
    try:
        from ray._private import worker

        node = worker._global_node
        if node is not None:
            node.kill_monitor(check_alive=False)
    except (AttributeError, ImportError, OSError):
        pass


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split())
    if isinstance(exc, UserError):
        return text
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


class Engine:
    """A Ray session for one command: ``with Engine(workers=2) as engine: ...`` (module docstring)."""

    def __init__(self, workers: int | None = None, address: str | None = None, *,
                 retries: int = DEFAULT_RETRIES) -> None:
        if workers is not None and workers < 1:
            raise UserError(f"--workers: must be a positive integer, got {workers}")
        if retries < 0:
            raise UserError(f"retries: must be >= 0, got {retries}")
        if address is not None and address.startswith("ray://"):
            raise UserError(f"--address {address}: Ray Client addresses are not supported (the client needs "
                            "ray[client], which rvd does not install); give the head node's HOST:PORT")
        self.requested_workers = workers
        self.address = address
        self.retries = retries
        self._owned = False
        self._ray: Any = None

    # ------------------------------------------------------------------ session
    def __enter__(self) -> Engine:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        """Start or join Ray (module docstring)."""
        if self.address is not None and _is_loopback(self.address) and "ray" not in sys.modules:
            # Ray rewrites a loopback address to the machine's own (services.resolve_ip_for_localhost), where
            # a cluster bound to 127.0.0.1 does not listen; with this switch, off, it keeps the loopback one.
            os.environ.setdefault(_SINGLE_MACHINE_SWITCH, "0")
        # Ray takes seconds to import and start; commands that never scale out never load it. A Ctrl-C while it
        # imports waits for the import: raised inside it, Python drops it in a finaliser (rvd.interrupts).
        with interrupts.deferred() as interrupted_import:
            import ray
        if interrupted_import():
            raise KeyboardInterrupt

        self._ray = ray
        if ray.is_initialized():
            return
        common = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        with interrupts.deferred() as interrupted:  # Ctrl-C while Ray starts: it starts, then stops cleanly
            if self.address is None:
                # address="local": always a new instance, never one a `ray start` left running here.
                with _single_machine_ray():
                    ray.init(address="local", num_cpus=self.requested_workers or os.cpu_count() or 1,
                             _node_ip_address=LOOPBACK, **common)
            else:
                try:
                    ray.init(address=self.address, **common)
                except (ConnectionError, RuntimeError, ValueError) as exc:
                    raise UserError(f"--address: cannot join the Ray cluster at {self.address!r}: "
                                    f"{_one_line(exc)}") from None
            self._owned = True
        if interrupted() or interrupts.received():  # one during the start, or one swallowed before it
            self.close()
            raise KeyboardInterrupt

    def close(self) -> None:
        """Shut the local instance down (or leave the cluster); a shared instance is left running.
        A Ctrl-C meanwhile waits for the shutdown to finish, then goes on."""
        if self._owned and self._ray is not None:
            with interrupts.deferred() as interrupted:
                if self.address is None:
                    _stop_autoscaler_monitor()
                self._ray.shutdown()
            self._owned = False
            if interrupted():
                raise KeyboardInterrupt
        self._owned = False

    @property
    def workers(self) -> int:
        """How many units run at once: ``workers`` if given, else the cluster's CPUs."""
        cpus = int(self._ray.cluster_resources().get("CPU", 1)) if self._ray is not None else 1
        return max(1, min(self.requested_workers, cpus) if self.requested_workers else cpus)

    # ------------------------------------------------------------------ work
    def map_unordered(self, fn: Callable[..., Any], units: Sequence[tuple[str, tuple[Any, ...]]], *,
                      num_cpus: float = 1.0, retries: int | None = None) -> Iterator[Outcome]:
        """Run ``fn(*args)`` for each ``(key, args)`` of ``units`` in Ray workers; yield outcomes as they end.

        ``fn`` must be importable by the workers (a module-level function). At most :attr:`workers`
        units are in flight; each asks Ray for ``num_cpus`` CPUs. A unit whose process dies is retried
        up to ``retries`` times (default: the engine's).
        """
        ray = self._ray
        remote = ray.remote(fn).options(num_cpus=num_cpus, max_retries=self.retries if retries is None else retries,
                                        retry_exceptions=False)
        queue = list(units)
        queue.reverse()
        in_flight: dict[Any, tuple[str, float]] = {}
        limit = self.workers
        try:
            while queue or in_flight:
                while queue and len(in_flight) < limit:
                    key, args = queue.pop()
                    in_flight[remote.remote(*args)] = (key, time.perf_counter())
                done, _ = ray.wait(list(in_flight), num_returns=1)
                interrupts.check()  # a Ctrl-C that a finaliser swallowed (rvd.interrupts)
                for ref in done:
                    key, t0 = in_flight.pop(ref)
                    yield self._outcome(ref, key, t0)
        except BaseException:  # Ctrl-C or a consumer that stops early: nothing may keep running
            for ref in in_flight:
                ray.cancel(ref, force=True)
            raise

    def map_ordered(self, fn: Callable[..., Any], units: Sequence[tuple[str, tuple[Any, ...]]], *,
                    num_cpus: float = 1.0, window: int | None = None) -> Iterator[Outcome]:
        """As :meth:`map_unordered`, but outcomes come in the order of ``units``, with at most
        ``window`` (default twice :attr:`workers`) submitted and not yet taken, so memory stays bounded."""
        ray = self._ray
        remote = ray.remote(fn).options(num_cpus=num_cpus, max_retries=self.retries, retry_exceptions=False)
        limit = window or 2 * self.workers
        pending: list[tuple[Any, str, float]] = []
        it = iter(units)
        try:
            for key, args in it:
                interrupts.check()
                pending.append((remote.remote(*args), key, time.perf_counter()))
                if len(pending) >= limit:
                    ref, k, t0 = pending.pop(0)
                    yield self._outcome(ref, k, t0)
            while pending:
                interrupts.check()
                ref, k, t0 = pending.pop(0)
                yield self._outcome(ref, k, t0)
        except BaseException:
            for ref, _, _ in pending:
                ray.cancel(ref, force=True)
            raise

    def _outcome(self, ref: Any, key: str, t0: float) -> Outcome:
        ray = self._ray
        try:
            value = ray.get(ref)
        except ray.exceptions.RayTaskError as exc:  # raised by the unit itself
            cause = exc.cause if getattr(exc, "cause", None) is not None else exc
            return Outcome(key, error=_one_line(cause), seconds=time.perf_counter() - t0)
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.OutOfMemoryError,
                ray.exceptions.TaskCancelledError, ray.exceptions.RayError) as exc:
            reason = {ray.exceptions.OutOfMemoryError: "out of memory"}.get(type(exc), "its worker process died")
            return Outcome(key, error=f"{reason} ({self.retries + 1} attempts): {type(exc).__name__}",
                           seconds=time.perf_counter() - t0)
        return Outcome(key, value=value, seconds=time.perf_counter() - t0)


def run_inline(fn: Callable[..., Any], units: Iterable[tuple[str, tuple[Any, ...]]]) -> Iterator[Outcome]:
    """The same contract as :meth:`Engine.map_unordered`, in this process, one unit after another
    (for one unit of work, where starting Ray would cost more than it saves)."""
    for key, args in units:
        t0 = time.perf_counter()
        try:
            value = fn(*args)
        except Exception as exc:  # as in a worker: the unit's own failure is its outcome
            yield Outcome(key, error=_one_line(exc), seconds=time.perf_counter() - t0)
            continue
        yield Outcome(key, value=value, seconds=time.perf_counter() - t0)
