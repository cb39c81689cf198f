"""Frames loaded ahead: a reader thread decodes the next frames while the current one is tracked (``slam.prefetch_frames``).

Decoding PNGs, undistorting and resizing release the GIL (OpenCV), so they overlap with the loop's work. The frames
come out in the loader's order, unchanged, and a loader error is raised where the loop asks for that frame, after
every frame before it; stopping early (an error in the loop, Ctrl-C) stops the reader.
"""
from __future__ import annotations

import queue
import threading
from typing import Iterable, Iterator, TypeVar

T = TypeVar("T")

_END = object()


class _Failure:
    def __init__(self, exc: BaseException):
        self.exc = exc


def prefetch(items: Iterable[T], depth: int, name: str = "dgslam-reader") -> Iterator[T]:
    """``items`` in order, read up to ``depth`` ahead by a background thread (``depth <= 0``: read in the caller)."""
    if depth <= 0:
        yield from items
        return
    q: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(x) -> bool:
        while not stop.is_set():
            try:
                q.put(x, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def reader() -> None:
        try:
            for x in items:
                if not put(x):
                    return
        except BaseException as e:  # noqa: BLE001 -- raised in the caller, at this position of the stream
            put(_Failure(e))
            return
        put(_END)

    t = threading.Thread(target=reader, name=name, daemon=True)
    t.start()
    try:
        while True:
            x = q.get()
            if x is _END:
                return
            if isinstance(x, _Failure):
                raise x.exc
            yield x
    finally:
        stop.set()
        t.join()
