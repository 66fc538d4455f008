"""The process-wide pool of the renderer's GL contexts, kept between drives (issue 14).

A generation worker records many drives in a row in one process. What a
:class:`~sensors.render.renderer.CameraRenderer` needs that depends on neither the drive's
static world nor its seed (its two EGL offscreen contexts, with their framebuffers, compiled
shader programs and the renderer's hooks, and each camera's per-pixel ray geometry) is built
once per *key* and lent to one renderer at a time; the renderer rebuilds only its per-drive
state (scene, meshes, lights, conditions, noise) and, on ``close()``, hands the contexts back
wiped of everything it uploaded. The key (built by the renderer) is the ``[cameras]`` setting that
shapes the contexts (``solo_viewport_px``): a context keeps a set of framebuffers per image size, so
drives of any rig, and of a look that draws each drive its own lens, share it.

Public API
----------
``release_cached_renderers() -> int``
    Destroy every idle pooled entry now (their EGL contexts); returns how many. Entries lent
    to a live renderer stay with it and come back to the pool when it closes. Registered with
    :mod:`atexit`; after that last call the pool keeps nothing.
``render_cache_info() -> RenderCacheInfo``
    ``hits``, ``misses`` (entries built), ``idle`` and ``lent`` counts, for tests and benchmarks.

Importing this module does not import pyrender: the harness may release the pool without it.
A forked child never touches the EGL state it inherits (it cannot own it): the pool forgets
its entries there, and the child builds its own.
"""

from __future__ import annotations

import atexit
import os
import threading
import warnings
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from typing import Protocol

#: Idle entries kept at most, over all keys (each holds two EGL contexts and up to three framebuffer sets
#: of 4x-multisampled colour and depth, some 50 MB each at 1280x960 by estimate); the least recently
#: returned is destroyed first.
MAX_IDLE_ENTRIES = 4


class PooledContexts(Protocol):
    """What the pool lends: built for ``key``; ``clear()`` drops one drive's state from it,
    ``destroy()`` frees its GL resources for good."""

    key: Hashable

    def clear(self) -> None: ...

    def destroy(self) -> None: ...


@dataclass(frozen=True)
class RenderCacheInfo:
    """Counts of the pool since the process started: ``hits`` (an idle entry lent again),
    ``misses`` (an entry built), ``idle`` (entries waiting now), ``lent`` (entries with a live
    renderer now)."""

    hits: int
    misses: int
    idle: int
    lent: int


class ContextPool:
    """Entries by key, each lent to one renderer at a time (two renderers alive at once get two)."""

    def __init__(self, max_idle: int = MAX_IDLE_ENTRIES) -> None:
        self.max_idle = max_idle
        self._lock = threading.Lock()
        self._idle: OrderedDict[int, PooledContexts] = OrderedDict()  # id(entry) -> entry, oldest first
        self._lent: dict[int, PooledContexts] = {}
        self._pid = os.getpid()
        self._closed = False
        self.hits = 0
        self.misses = 0

    def acquire(self, key: Hashable, build: Callable[[], PooledContexts]) -> PooledContexts:
        """An idle entry of ``key``, or a new one from ``build()``; lent until :meth:`give_back`."""
        with self._lock:
            self._check_pid()
            found = next((i for i, e in reversed(self._idle.items()) if e.key == key), None)
            if found is not None:
                entry = self._idle.pop(found)
                self._lent[found] = entry
                self.hits += 1
                return entry
        entry = build()  # outside the lock: builds GL contexts
        with self._lock:
            self._lent[id(entry)] = entry
            self.misses += 1
        return entry

    def give_back(self, entry: PooledContexts) -> None:
        """Take a lent entry back: wipe the drive's state from it and keep it idle, or destroy it
        (the pool is closed, or over :attr:`max_idle`: then the oldest idle one goes)."""
        with self._lock:
            self._check_pid()
            if self._lent.pop(id(entry), None) is None:
                return  # not ours (inherited over a fork, or given back twice)
        try:
            entry.clear()
        except Exception:
            _destroy(entry)  # a context that cannot be wiped is not lent again
            raise
        evicted: list[PooledContexts] = []
        with self._lock:
            if self._closed:
                evicted.append(entry)
            else:
                self._idle[id(entry)] = entry
                while len(self._idle) > self.max_idle:
                    evicted.append(self._idle.popitem(last=False)[1])
        for e in evicted:
            _destroy(e)

    def release(self, *, close: bool = False) -> int:
        """Destroy every idle entry; with ``close`` also every entry given back later. Returns the
        number destroyed."""
        with self._lock:
            self._check_pid()
            idle = list(self._idle.values())
            self._idle.clear()
            self._closed = self._closed or close
        for e in idle:
            _destroy(e)
        return len(idle)

    def info(self) -> RenderCacheInfo:
        with self._lock:
            self._check_pid()
            return RenderCacheInfo(hits=self.hits, misses=self.misses, idle=len(self._idle), lent=len(self._lent))

    def forget_inherited(self) -> None:
        """In a forked child: drop every entry without a GL call (the EGL state is the parent's).
        They are kept referenced so that no destructor touches that state either."""
        _INHERITED.extend([*self._idle.values(), *self._lent.values()])
        self._idle.clear()
        self._lent.clear()
        self._pid = os.getpid()
        self._lock = threading.Lock()

    def _check_pid(self) -> None:
        if self._pid != os.getpid():  # forked without the at-fork hook (it is registered below)
            self.forget_inherited()


#: Entries inherited over a fork: never used, never destroyed.
_INHERITED: list[PooledContexts] = []


def _destroy(entry: PooledContexts) -> None:
    try:
        entry.destroy()
    except Exception as exc:  # GL teardown failing cannot spoil frames already rendered; say so and go on
        warnings.warn(f"camera renderer: destroying pooled GL contexts failed: {exc!r}", RuntimeWarning,
                      stacklevel=3)


#: The process's pool (the renderer's ``reuse_contexts=True`` takes from it).
POOL = ContextPool()


def release_cached_renderers() -> int:
    """Destroy the pooled GL contexts that no renderer holds now; returns how many entries went.

    Renderers made afterwards build fresh ones (and pool those in turn)."""
    return POOL.release()


def render_cache_info() -> RenderCacheInfo:
    """The pool's counts: hits, misses, idle and lent entries."""
    return POOL.info()


def _release_at_exit() -> None:
    POOL.release(close=True)


atexit.register(_release_at_exit)
os.register_at_fork(after_in_child=POOL.forget_inherited)
