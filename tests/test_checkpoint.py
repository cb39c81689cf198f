"""dgslam.slam.checkpoint: the pickling with content-addressed tensor blobs keeps identities, aliasing, parameters
and optimiser state; unchanged tensors are not written again; unreferenced blobs are dropped only after a commit; the
config comparison names the keys. (Kill-and-resume of whole runs: tests/test_faults.py.)"""
from __future__ import annotations

import hashlib
import os

import numpy as np
import torch

from dgslam.slam import checkpoint as ck
from dgslam.slam.resume import config_differences


def _store(tmp_path):
    return ck.BlobStore(tmp_path / "blobs")


def test_round_trip_keeps_identity_and_distinct_equal_tensors(tmp_path):
    store = _store(tmp_path)
    big = torch.arange(40000, dtype=torch.float32).reshape(200, 200)
    z1, z2 = torch.zeros(100, 200), torch.zeros(100, 200)  # equal bytes, distinct objects (one blob)
    view = big.t()  # a strided view
    small = torch.tensor([1.0, 2.0])
    arr = np.arange(50000, dtype=np.int32).reshape(250, 200)
    obj = {"a": big, "again": big, "z1": z1, "z2": z2, "view": view, "small": small, "arr": arr, "list": [big, 3]}
    token = store.begin()
    data, names = ck.dumps(obj, store, token)
    store.end(token)
    assert len(names) == 4  # big, zeros, the view's bytes, the array
    out = ck.loads(data, store)
    assert out["a"] is out["again"] is out["list"][0]
    assert out["z1"] is not out["z2"]
    out["z1"] += 1
    assert float(out["z2"].sum()) == 0.0
    assert torch.equal(out["a"], big) and torch.equal(out["view"], view) and out["view"].stride() == view.stride()
    assert torch.equal(out["small"], small)
    assert np.array_equal(out["arr"], arr) and out["arr"].dtype == arr.dtype


def test_parameters_and_adam_state_continue_exactly(tmp_path):
    torch.manual_seed(0)
    p = torch.nn.Parameter(torch.randn(300, 100))
    opt = torch.optim.Adam([p], lr=0.01)
    target = torch.randn(300, 100)
    for _ in range(3):
        opt.zero_grad()
        ((p - target) ** 2).sum().backward()
        opt.step()
    store = _store(tmp_path)
    token = store.begin()
    data, _ = ck.dumps({"p": p, "opt": opt}, store, token)
    store.end(token)
    back = ck.loads(data, store)
    q, opt2 = back["p"], back["opt"]
    assert isinstance(q, torch.nn.Parameter) and q.requires_grad
    assert opt2.param_groups[0]["params"][0] is q and q in opt2.state
    for param, o in ((p, opt), (q, opt2)):
        o.zero_grad()
        ((param - target) ** 2).sum().backward()
        o.step()
    assert torch.equal(p.detach(), q.detach())


def test_unchanged_tensors_are_not_rewritten_and_collect_waits_for_commits(tmp_path):
    store = _store(tmp_path)
    t = torch.ones(200, 200)
    tok = store.begin()
    _, n1 = ck.dumps([t], store, tok)
    store.end(tok)
    (name,) = n1
    path = store.folder / f"{name}.bin"
    mtime = path.stat().st_mtime_ns
    tok = store.begin()
    _, n2 = ck.dumps([t], store, tok)
    store.end(tok)
    assert n2 == n1 and path.stat().st_mtime_ns == mtime
    t.mul_(2)  # changed in place: new bytes, a new blob
    tok = store.begin()
    _, n3 = ck.dumps([t], store, tok)
    assert n3 != n1
    # a commit of the first checkpoint must not drop what the pending one refers to
    assert store.collect(n1) == 0
    store.end(tok)
    assert store.collect(n3) == 1 and not path.exists()


def test_write_read_and_missing_checkpoint(tmp_path):
    store = ck.BlobStore(ck.folder_of(tmp_path) / "blobs")
    tok = store.begin()
    main, names = ck.dumps({"x": torch.ones(100, 200)}, store, tok)
    ck.write(ck.folder_of(tmp_path), store, {"seed": 0}, 12, 11, 3.5, main, b"", names)
    store.end(tok)
    got = ck.read(tmp_path)
    assert (got.position, got.frames, got.loop_s, got.config) == (12, 11, 3.5, {"seed": 0})
    assert torch.equal(ck.loads(got.main, got.store)["x"], torch.ones(100, 200))
    assert not list(ck.folder_of(tmp_path).rglob("*.tmp"))
    ck.remove(tmp_path)
    try:
        ck.read(tmp_path)
    except ck.CheckpointError as e:
        assert str(tmp_path) in str(e)
    else:
        raise AssertionError("expected CheckpointError")


def test_config_differences_name_the_keys():
    a = {"seed": 0, "mapping": {"iters": 40, "lr": 0.1}, "output": {"dir": "a"}, "slam": {"pipelined": True}}
    b = {"seed": 0, "mapping": {"iters": 20, "lr": 0.1}, "output": {"dir": "b"}, "slam": {"pipelined": False}}
    assert config_differences(a, b) == ["mapping.iters: 40 -> 20"]


def test_blobs_are_synced_before_the_state_and_only_committed_ones_are_trusted(tmp_path, monkeypatch):
    """Blobs are written without an fsync each; one os.sync() precedes the rename of state.pkl. A blob file the
    committed state does not name (left by a crash before that sync: it may hold anything) is written again when a
    later checkpoint needs it, and stray ones are removed by the next commit."""
    folder = ck.folder_of(tmp_path)
    events = []
    real_sync, real_write = os.sync, ck._fsync_write
    monkeypatch.setattr(ck.os, "sync", lambda: (events.append("sync"), real_sync())[1])
    monkeypatch.setattr(ck, "_fsync_write", lambda p, d: (events.append(p.name), real_write(p, d))[1])
    a, b = torch.arange(2000.0), torch.arange(2000.0) * 3
    store = ck.BlobStore(folder / "blobs")
    tok = store.begin()
    main, names = ck.dumps({"a": a}, store, tok)
    ck.write(folder, store, {"seed": 0}, 1, 1, 0.0, main, b"", names)
    store.end(tok)
    assert events == ["sync", ck.STATE_NAME]
    torn = hashlib.blake2b(ck._raw_bytes(b), digest_size=20).hexdigest()
    (store.folder / f"{torn}.bin").write_bytes(b"torn")  # b's blob as a crash may leave it
    stray = store.folder / ("0" * 40 + ".bin")
    stray.write_bytes(b"x")
    fresh = ck.BlobStore(folder / "blobs")  # the resuming process
    tok = fresh.begin()
    main, names = ck.dumps({"a": a, "b": b}, fresh, tok)
    ck.write(folder, fresh, {"seed": 0}, 2, 2, 0.0, main, b"", names)
    fresh.end(tok)
    got = ck.loads(ck.read(tmp_path).main, ck.BlobStore(folder / "blobs"))
    assert torch.equal(got["a"], a) and torch.equal(got["b"], b)
    assert not stray.exists()
