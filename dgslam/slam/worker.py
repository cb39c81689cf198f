"""The mapping worker (``slam.pipelined``): every change to the map runs as a task, in submission order.

The SLAM loop (:class:`dgslam.slam.system.DGSLAM`, through :mod:`dgslam.slam.map_side`) never touches the
:class:`~dgslam.mapping.mapper.Mapper` directly: it submits tasks (map a keyframe, replace a keyframe's pose or static mask) and calls :meth:`wait` before
anything reads the map (fine tracking, the exposure of the last keyframe, the end of the run). Tasks run one at a
time in the order they were submitted, so the map goes through exactly the states of the sequential order and the
result is identical; the only difference is *when*: pipelined, a background thread runs them while the caller goes on
with the front end; sequential (``pipelined=False``), :meth:`submit` runs the task at once.

A task that raises stops the worker: the tasks queued behind it are dropped and the next :meth:`submit` or
:meth:`wait` raises :class:`MappingWorkerError` from the task's exception (so a failure inside mapping stops the run
with that error instead of hanging). Tasks run with ``threads`` torch intra-op threads (torch's thread count is per
thread): the worker thread sets it once; inline, it is set around each task and restored.
"""
from __future__ import annotations

import threading
from collections import deque
from typing import Callable, Optional

from dgslam.utils.threads import set_torch_threads


class MappingWorkerError(RuntimeError):
    """A mapping task failed in the worker; ``__cause__`` is the task's own exception."""


class MappingWorker:
    """Ordered task runner: a background thread when ``pipelined``, inline otherwise.

    Args:
        pipelined: run tasks in a background thread (True) or at :meth:`submit` (False).
        threads: torch intra-op threads of the tasks (None = leave as it is).
        name: the thread's name (logs, debuggers).
    """

    def __init__(self, pipelined: bool, threads: Optional[int] = None, name: str = "dgslam-mapping"):
        self.pipelined = bool(pipelined)
        self.threads = threads
        self._tasks: deque = deque()
        self._cv = threading.Condition()
        self._running = False  # a task is being run
        self._error: Optional[BaseException] = None
        self._error_task = ""
        self._closed = False
        self._thread: Optional[threading.Thread] = None
        if self.pipelined:
            self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ caller side
    def submit(self, fn: Callable, *args, name: str = "", **kwargs) -> None:
        """Queue ``fn(*args, **kwargs)`` after every task submitted before it (run it now when sequential)."""
        self._raise_if_failed()
        if self._closed:
            raise RuntimeError("MappingWorker.submit after close()")
        label = name or getattr(fn, "__name__", "task")
        if not self.pipelined:
            old = set_torch_threads(self.threads) if self.threads is not None else None
            try:
                fn(*args, **kwargs)
            except BaseException as e:
                self._error, self._error_task = e, label
                raise MappingWorkerError(
                    f"the mapping task {label!r} failed: {type(e).__name__}: {e}") from e
            finally:
                if old is not None:
                    set_torch_threads(old)
            return
        with self._cv:
            self._tasks.append((fn, args, kwargs, label))
            self._cv.notify_all()

    def wait(self) -> None:
        """Block until every submitted task has run; raise :class:`MappingWorkerError` if one failed."""
        if self.pipelined:
            with self._cv:
                while (self._tasks or self._running) and self._error is None:
                    self._cv.wait()
        self._raise_if_failed()

    @property
    def idle(self) -> bool:
        """No task queued or running (a non-blocking look)."""
        with self._cv:
            return not self._tasks and not self._running

    def close(self, wait: bool = True) -> None:
        """Stop the thread (after the queued tasks when ``wait``; dropping them otherwise). Never raises the tasks'
        errors (call :meth:`wait` for that)."""
        with self._cv:
            if not wait:
                self._tasks.clear()
            self._closed = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join()
            self._thread = None

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise MappingWorkerError(
                f"the mapping worker failed in task {self._error_task!r}: {type(self._error).__name__}: {self._error}"
            ) from self._error

    # ------------------------------------------------------------------ worker side
    def _loop(self) -> None:
        if self.threads is not None:
            set_torch_threads(self.threads)
        while True:
            with self._cv:
                while not self._tasks and not self._closed:
                    self._cv.wait()
                if not self._tasks:  # closed and drained
                    return
                fn, args, kwargs, label = self._tasks.popleft()
                self._running = True
            try:
                fn(*args, **kwargs)
            except BaseException as e:  # noqa: BLE001 -- handed to the caller, who re-raises it
                with self._cv:
                    self._error, self._error_task = e, label
                    self._tasks.clear()
            finally:
                with self._cv:
                    self._running = False
                    self._cv.notify_all()
