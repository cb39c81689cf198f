"""Checkpoints of a running SLAM system, written so that a kill at any instant leaves the previous one readable.

A checkpoint is the whole state of :class:`dgslam.slam.system.DGSLAM` after some frame, as each part's own versioned
``state_dict`` (the Gaussian map and its optimiser, the mapped keyframes, the front end's poses, depths, graph and
flow caches, the keyframe registry, the online trajectory, the random generators), plus the stream position, the loop
time so far and the config. Resuming from it
and running to the end gives the same files as a run never stopped (tests/test_faults.py and tests/test_resume.py
kill runs and compare).

Layout (in the run folder)::

    checkpoint/state.pkl          the latest checkpoint: small objects pickled, large tensors by reference
    checkpoint/blobs/<hash>.bin   the bytes of one large tensor (content-addressed: written once, shared by
                                  every checkpoint that still holds the tensor)

Each file is written to a temporary name and renamed. Blobs are not flushed one by one (an fsync per file was most
of a checkpoint's cost: ~100 new small blobs per keyframe in a long run); before ``state.pkl`` is renamed into place,
one ``os.sync()`` makes every blob it names durable, and ``state.pkl`` itself is fsync'ed. A blob written after the
last commit may be torn by a crash, so a new process trusts only the blobs the committed ``state.pkl`` names (others
are written again when needed and removed by the next commit). Blobs no checkpoint names any more are removed only after
the rename. So the folder always holds one complete checkpoint (or none, before the first).

Only plain data is pickled (each part's ``state_dict``: containers of tensors, numbers, arrays and small records);
the loader, the models, the worker and the config are rebuilt by the resuming run (the config is compared key by key
first, :func:`dgslam.slam.resume.config_differences`).

Why a commit may remove every blob its own ``state.pkl`` does not name (two guarantees, each by construction):

* **Nothing live refers to a blob.** :func:`loads` copies the bytes of every blob a checkpoint names into fresh
  memory before it returns (``persistent_load`` reads into a ``bytearray``; no tensor maps a file), and
  :meth:`DGSLAM.restore <dgslam.slam.system.DGSLAM.restore>` loads both parts before the first frame. A resumed process
  starts with an empty identity cache (``BlobStore._known``) and reuses a cached name only while its file is present,
  so every blob a later checkpoint needs is put into the store (and named in its set) when it is pickled.
* **One process per run folder.** A second writer would collect the blobs of the first one's checkpoints (its
  ``names`` cannot know the other's): that made ``--resume`` fail with "checkpoint blob ... is missing" after a
  ``kill -9`` that had killed only the shell around a run, which went on beside the resumed one. ``dgslam run`` holds
  the folder's lock for its whole life (dgslam/slam/runlock.py; the kernel drops it however the process dies).

tests/test_resume.py kills a run from outside and inside :func:`write` (``state.pkl`` half written; renamed but the
old blobs not yet collected), resumes each time, and compares the finished files byte for byte with a run never
stopped; ``scripts/bench_resume.py`` does the same at random points.
"""
from __future__ import annotations

import hashlib
import io
import os
import pickle
import shutil
import threading
import weakref
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import numpy as np
import torch

VERSION = 2  # 2: each part's explicit, versioned state_dict (1: the loop object's __dict__, pickled)
DIR_NAME = "checkpoint"
STATE_NAME = "state.pkl"
BLOB_MIN_BYTES = 4 * 1024  # tensors whose storage is at least this large go to blobs/ (smaller ones are pickled inline)

class CheckpointError(RuntimeError):
    """No usable checkpoint, or one that does not belong to this config."""


def _fsync_path(path: Path) -> None:
    """fsync an existing file or folder by path."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomic(path: Path, data: bytes, durable: bool) -> None:
    """Write ``data`` to ``path`` atomically (temporary file, rename); ``durable``: fsync the file before the rename
    and the folder after it (else it is made durable later, :meth:`BlobStore.sync`)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            if durable:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        raise OSError(e.errno, f"{e.strerror} (writing the checkpoint file {path})") from e
    finally:
        if tmp.exists():
            tmp.unlink()
    if durable:
        try:
            _fsync_path(path.parent)
        except OSError:  # folders cannot be fsync'ed everywhere
            pass


def _fsync_write(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably (temporary file, fsync, rename, fsync of the folder)."""
    _write_atomic(path, data, durable=True)


def _committed_blobs(folder: Path) -> set[str]:
    """Names of the blobs the committed ``state.pkl`` beside ``folder`` refers to (empty when there is none)."""
    try:
        d = pickle.loads((folder.parent / STATE_NAME).read_bytes())
        return set(d["blobs"]) if isinstance(d, dict) and "blobs" in d else set()
    except Exception:  # none yet, or damaged: then nothing in the folder is trusted
        return set()


def _raw_bytes(t: torch.Tensor) -> bytes:
    c = t.detach().to("cpu").contiguous()
    if c.numel() == 0:
        return b""
    return c.reshape(-1).view(torch.uint8).numpy().tobytes()


class BlobStore:
    """Content-addressed tensor bytes in ``folder`` (thread-safe: the loop and the mapping worker both store).

    A tensor's hash is remembered by identity, in-place version and data pointer, so an unchanged tensor (a keyframe's
    image) is neither hashed nor written again; tensors that require grad (the map's parameters) are always hashed.
    """

    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self._lock = threading.Lock()
        self._known: dict[int, tuple[Any, int, int, str]] = {}  # id -> (weakref, _version, data_ptr, name)
        self._present: Optional[set[str]] = None  # names whose file holds their bytes
        self._untrusted: set[str] = set()  # files found on disk that the committed checkpoint does not name
        self._unsynced: list[Path] = []  # blob files written since the last sync()
        self._pending: dict[int, set[str]] = {}  # token -> names a not yet committed checkpoint refers to
        self._next_token = 0

    def _names_on_disk(self) -> set[str]:
        if self._present is None:
            on_disk = {p.stem for p in self.folder.glob("*.bin")} if self.folder.is_dir() else set()
            trusted = _committed_blobs(self.folder) if on_disk else set()
            self._present = on_disk & trusted
            self._untrusted = on_disk - trusted
        return self._present

    def sync(self) -> None:
        """Make every blob written so far durable (one ``os.sync()``; an fsync per file where there is none)."""
        with self._lock:
            paths, self._unsynced = self._unsynced, []
        if not paths:
            return
        if hasattr(os, "sync"):
            os.sync()
            return
        for p in paths:  # pragma: no cover - platforms without sync()
            try:
                _fsync_path(p)
            except FileNotFoundError:  # collected since
                continue

    def put(self, t: torch.Tensor, token: int) -> str:
        """Store ``t``'s bytes (if new) and return their name, protected by ``token`` (:meth:`begin`)."""
        key = id(t)
        cacheable = not t.requires_grad
        with self._lock:
            hit = self._known.get(key)
            if (cacheable and hit is not None and hit[0]() is t and hit[1] == t._version and hit[2] == t.data_ptr()
                    and hit[3] in self._names_on_disk()):
                self._pending[token].add(hit[3])
                return hit[3]
        version, ptr = t._version, t.data_ptr()
        name = self.put_bytes(_raw_bytes(t), token)
        if cacheable:
            with self._lock:
                self._known[key] = (weakref.ref(t), version, ptr, name)
        return name

    def put_bytes(self, data: bytes, token: int) -> str:
        """Store ``data`` (if new) and return its name, protected by ``token``."""
        name = hashlib.blake2b(data, digest_size=20).hexdigest()
        with self._lock:
            present = name in self._names_on_disk()
            self._pending[token].add(name)  # from now on collect() leaves it alone
        if not present:
            self.folder.mkdir(parents=True, exist_ok=True)
            path = self.folder / f"{name}.bin"
            _write_atomic(path, data, durable=False)
            with self._lock:
                self._names_on_disk().add(name)
                self._untrusted.discard(name)
                self._unsynced.append(path)
        return name

    def read(self, name: str) -> bytes:
        path = self.folder / f"{name}.bin"
        try:
            return path.read_bytes()
        except OSError as e:
            raise CheckpointError(f"checkpoint blob {path} is missing or unreadable ({e})") from None

    def begin(self) -> int:
        """A token under which stored names are protected from :meth:`collect` until :meth:`end` (a checkpoint
        being pickled, or pickled but not yet committed)."""
        with self._lock:
            token = self._next_token
            self._next_token += 1
            self._pending[token] = set()
            return token

    def end(self, token: int) -> None:
        with self._lock:
            self._pending.pop(token, None)

    def collect(self, keep: set[str]) -> int:
        """Remove every blob not in ``keep`` nor protected by a pending checkpoint; the number removed."""
        with self._lock:
            protected = set(keep).union(*self._pending.values()) if self._pending else set(keep)
            drop = [n for n in self._names_on_disk() if n not in protected]
            drop += [n for n in self._untrusted if n not in protected]
            self._untrusted = set()
            for n in drop:
                try:
                    (self.folder / f"{n}.bin").unlink()
                except FileNotFoundError:
                    pass
                self._names_on_disk().discard(n)
            if drop:
                gone = set(drop)
                self._known = {k: v for k, v in self._known.items() if v[3] not in gone and v[0]() is not None}
            else:
                self._known = {k: v for k, v in self._known.items() if v[0]() is not None}
            return len(drop)


class _Pickler(pickle.Pickler):
    """Pickles large tensors by reference to the blob store (identity kept: one object per tensor on load)."""

    def __init__(self, file, store: BlobStore, token: int):
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.store = store
        self.token = token
        self.names: set[str] = set()
        self._ids: dict[int, int] = {}
        self._alive: list = []  # keeps the pickled tensors alive so their ids stay unique during the dump

    def persistent_id(self, obj):
        if type(obj) is np.ndarray:
            if obj.nbytes < BLOB_MIN_BYTES or obj.dtype.hasobject:
                return None
            name = self.store.put_bytes(np.ascontiguousarray(obj).tobytes(), self.token)
            self.names.add(name)
            return ("ndarray", -1, name, obj.dtype.str, tuple(obj.shape), None, False, False, "cpu")
        if type(obj) not in (torch.Tensor, torch.nn.Parameter):
            return None
        key = self._ids.get(id(obj))
        if key is None:
            key = self._ids[id(obj)] = len(self._ids)
            self._alive.append(obj)
        if obj.untyped_storage().nbytes() < BLOB_MIN_BYTES:  # inline: the raw bytes (much faster than torch's reduce)
            return ("small", key, _raw_bytes(obj), str(obj.dtype).removeprefix("torch."), tuple(obj.shape),
                    tuple(obj.stride()), isinstance(obj, torch.nn.Parameter), bool(obj.requires_grad), str(obj.device))
        name = self.store.put(obj, self.token)
        self.names.add(name)
        stride = tuple(obj.stride())
        return ("tensor", key, name, str(obj.dtype).removeprefix("torch."), tuple(obj.shape), stride,
                isinstance(obj, torch.nn.Parameter), bool(obj.requires_grad), str(obj.device))


class _Unpickler(pickle.Unpickler):
    def __init__(self, file, store: BlobStore, device: Optional[torch.device]):
        super().__init__(file)
        self.store = store
        self.device = device
        self._objs: dict[int, torch.Tensor] = {}

    def persistent_load(self, pid):
        kind, key, name, dtype, shape, stride, is_param, requires_grad, device = pid
        if kind == "ndarray":
            return np.frombuffer(self.store.read(name), dtype=np.dtype(dtype)).reshape(shape).copy()
        if kind not in ("tensor", "small"):
            raise CheckpointError(f"unknown reference {kind!r} in the checkpoint")
        if key in self._objs:
            return self._objs[key]
        data = self.store.read(name) if kind == "tensor" else name  # "small": the bytes themselves
        dt = getattr(torch, dtype)
        flat = torch.frombuffer(bytearray(data), dtype=torch.uint8) if data else torch.zeros(0, dtype=torch.uint8)
        t = flat.view(dt).reshape(shape)
        if stride != tuple(t.stride()) and 0 not in stride and t.numel():
            t = torch.empty_strided(shape, stride, dtype=dt).copy_(t)
        dev = torch.device(device) if self.device is None else self.device
        if dev.type == "cuda" and not torch.cuda.is_available():
            raise CheckpointError("the checkpoint holds CUDA tensors but no GPU is available")
        t = t.to(dev)
        if is_param:
            t = torch.nn.Parameter(t, requires_grad=requires_grad)
        elif requires_grad:
            t.requires_grad_(True)
        self._objs[key] = t
        return t


def dumps(obj: Any, store: BlobStore, token: int) -> tuple[bytes, set[str]]:
    """Pickle ``obj`` with its large tensors in ``store`` (protected under ``token`` until ``store.end(token)``):
    (bytes, the blob names it refers to)."""
    buf = io.BytesIO()
    p = _Pickler(buf, store, token)
    p.dump(obj)
    return buf.getvalue(), p.names


def loads(data: bytes, store: BlobStore, device: Optional[torch.device] = None) -> Any:
    """The inverse of :func:`dumps` (tensors go to ``device``, or to the device they were on)."""
    return _Unpickler(io.BytesIO(data), store, device).load()


@dataclass
class Checkpoint:
    """One checkpoint as read from disk (see the module docstring)."""

    folder: Path
    config: dict  # the run's config, every key (dgslam.config.to_dict)
    position: int  # sequence index of the next frame to read
    frames: int  # frames stepped so far
    loop_s: float  # seconds of SLAM loop so far (for frames/s of the resumed run)
    main: bytes  # the tracking side's state (pickled with blobs)
    worker: bytes  # the mapping side's state
    store: BlobStore
    extra: dict


def folder_of(run_dir: str | os.PathLike) -> Path:
    return Path(run_dir) / DIR_NAME


def exists(run_dir: str | os.PathLike) -> bool:
    return (folder_of(run_dir) / STATE_NAME).is_file()


def read(run_dir: str | os.PathLike) -> Checkpoint:
    """The last complete checkpoint of a run folder; :class:`CheckpointError` naming the folder when there is none."""
    folder = folder_of(run_dir)
    path = folder / STATE_NAME
    if not path.is_file():
        raise CheckpointError(f"no checkpoint to resume from in {Path(run_dir)} (expected {path}; checkpoints are "
                              f"written every output.checkpoint_every keyframes, and removed when a run finishes)")
    try:
        d = pickle.loads(path.read_bytes())
    except Exception as e:  # a complete file is always renamed into place: this is damage from outside
        raise CheckpointError(f"checkpoint {path} is unreadable ({type(e).__name__}: {e})") from None
    if not isinstance(d, dict) or d.get("version") != VERSION:
        raise CheckpointError(f"checkpoint {path} has version {d.get('version') if isinstance(d, dict) else '?'}, "
                              f"this dgslam reads version {VERSION}: run again without --resume (or with the dgslam "
                              f"that wrote it)")
    store = BlobStore(folder / "blobs")
    missing = [n for n in d["blobs"] if not (store.folder / f"{n}.bin").is_file()]
    if missing:
        raise CheckpointError(f"checkpoint {path} refers to {len(missing)} missing blob(s) in {store.folder}, e.g. {missing[0]}")
    return Checkpoint(folder, d["config"], d["position"], d["frames"], d["loop_s"], d["main"], d["worker"], store,
                      d.get("extra", {}))


def write(folder: Path, store: BlobStore, config: dict, position: int, frames: int, loop_s: float, main: bytes,
          worker: bytes, names: set[str], extra: Optional[dict] = None) -> None:
    """Commit one checkpoint (its blobs are already in ``store``), then drop the blobs no longer referred to."""
    folder.mkdir(parents=True, exist_ok=True)
    d = {"version": VERSION, "config": config, "position": int(position), "frames": int(frames),
         "loop_s": float(loop_s), "main": main, "worker": worker, "blobs": sorted(names), "extra": extra or {}}
    store.sync()  # every blob it names is on disk before the state that names them
    _fsync_write(folder / STATE_NAME, pickle.dumps(d, protocol=pickle.HIGHEST_PROTOCOL))
    store.collect(names)


def remove(run_dir: str | os.PathLike) -> None:
    """Delete a run folder's checkpoint (the run finished)."""
    folder = folder_of(run_dir)
    if folder.is_dir():
        shutil.rmtree(folder, ignore_errors=True)
