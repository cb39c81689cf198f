"""The front end as the SLAM loop drives it (dgslam.frontend.frontend.CoarseTracker): a new keyframe waits for its
mask after one BA round, nothing else may come between, and the explicit state (state_dict / load_state_dict) continues
a run bit for bit (classical operator, DROID operator with a small random network)."""
import pickle

import numpy as np
import pytest
import torch

from dgslam.frontend.cells import mask_to_cells
from dgslam.frontend.frontend import STATE_VERSION, Frontend
from dgslam.frontend.interface import CoarseTracker, KeyframeUpdate
from dgslam.frontend.operators import ClassicalUpdate, DroidUpdate
from dgslam.frontend.network.droid_net import DroidNet, NetSize
from frontend_scene import H, INTR, W, OracleUpdate, frames_of, small_cfg, track, trajectory

pytestmark = pytest.mark.usefixtures("one_torch_thread")
CPU = torch.device("cpu")


def _box_mask(y0=8, y1=40, x0=16, x1=56):
    m = torch.ones(H, W, dtype=torch.bool)
    m[y0:y1, x0:x1] = False
    return m


def _first_needs_mask(fe, frames):
    """Track until a frame returns needs_mask; (its result, the frames after it)."""
    for k, f in enumerate(frames):
        r = fe.track(f)
        if r.needs_mask:
            return r, frames[k + 1:]
    raise AssertionError("no keyframe waited for its mask")


def test_a_new_keyframe_waits_for_its_mask_after_one_round():
    poses = trajectory(12)
    frames = frames_of(poses)
    fe = Frontend(small_cfg(), INTR, CPU, update_op=OracleUpdate(poses))
    assert isinstance(fe, CoarseTracker)
    first = fe.track(frames[0])
    assert first.is_keyframe and not first.needs_mask and torch.equal(first.pose_c2w, torch.eye(4, dtype=torch.float64))
    r, _ = _first_needs_mask(fe, frames[1:])
    # the pose the keyframe has after its first round, as the loop reads it (not orthonormalised)
    assert r.is_keyframe and r.pose_c2w.dtype == torch.float64 and r.pose_c2w.device.type == "cpu"
    assert torch.equal(r.pose_c2w, fe.keyframe_pose(r.index))
    assert list(r.window) == fe.keyframe_ids() and r.index in r.window
    assert all(torch.equal(P, fe.keyframe_pose(k)) for k, P in r.window.items())
    done = fe.complete_keyframe(r.index, _box_mask())
    assert done.is_keyframe and not done.needs_mask and done.index == r.index
    assert torch.equal(fe.window[r.index].mask, mask_to_cells(_box_mask(), 0.5, 0).to(torch.float64)) or done.dropped


def test_completing_with_none_keeps_the_frames_own_mask():
    """complete_keyframe(index, None) and complete_keyframe(index, the mask given to track) run the same rounds: the
    same trajectory bit for bit; another mask changes it (the remaining rounds use what it gives)."""
    poses = trajectory(12)
    frames = frames_of(poses)
    box = (1, 5, 2, 7)  # grid cells whose oracle flow is garbage
    static = _box_mask(box[0] * 8, box[1] * 8, box[2] * 8, box[3] * 8)
    runs = {}
    for name, kf_mask in (("none", None), ("same", static), ("all_static", torch.ones(H, W, dtype=torch.bool))):
        fe = Frontend(small_cfg(mask_target_frame=False), INTR, CPU, update_op=OracleUpdate(poses, corrupt_box=box))
        res = [track(fe, f, static, keyframe_static=kf_mask) for f in frames]
        runs[name] = (torch.stack([r.pose_c2w for r in res]), fe.finish(None, None, 1)[0])
    assert torch.equal(runs["none"][0], runs["same"][0]) and torch.equal(runs["none"][1], runs["same"][1])
    assert not torch.equal(runs["none"][1], runs["all_static"][1])


def test_nothing_may_come_between_track_and_complete_keyframe():
    poses = trajectory(12)
    frames = frames_of(poses)
    ref = Frontend(small_cfg(), INTR, CPU, update_op=OracleUpdate(poses))
    want = [track(ref, f).pose_c2w for f in frames]
    fe = Frontend(small_cfg(), INTR, CPU, update_op=OracleUpdate(poses))
    got = [fe.track(frames[0]).pose_c2w]
    r, rest = _first_needs_mask(fe, frames[1:])
    got += [want[k] for k in range(1, r.index)]  # the non-keyframes before it (compared by the reference)
    nxt = rest[0]
    calls = [lambda: fe.track(nxt), lambda: fe.relocalise(nxt, torch.eye(4, dtype=torch.float64)),
             lambda: fe.apply(KeyframeUpdate(r.index, static=_box_mask())), lambda: fe.flow_cost(r.index),
             lambda: fe.undo_last(), lambda: fe.finish(None, None, 1), lambda: fe.state_dict(),
             lambda: fe.load_state_dict({"version": STATE_VERSION})]
    for call in calls:
        with pytest.raises(RuntimeError, match=f"keyframe {r.index} waits for complete_keyframe"):
            call()
    with pytest.raises(RuntimeError, match=f"complete_keyframe\\({r.index + 1}\\)"):
        fe.complete_keyframe(r.index + 1, None)
    # nothing was changed by the refused calls
    got.append(fe.complete_keyframe(r.index, None).pose_c2w)
    got += [track(fe, f).pose_c2w for f in rest]
    assert all(torch.equal(a, b) for a, b in zip(got[r.index:], want[r.index:]))
    with pytest.raises(RuntimeError, match="no keyframe waits for its mask"):
        fe.complete_keyframe(frames[-1].index, None)


def test_no_first_round_no_wait():
    poses = trajectory(10)
    fe = Frontend(small_cfg(iters1=0, iters2=2), INTR, CPU, update_op=OracleUpdate(poses))
    res = [fe.track(f) for f in frames_of(poses)]
    assert sum(r.is_keyframe for r in res) >= 3 and not any(r.needs_mask for r in res)


def _plain(x, path="state"):
    """Every leaf of a state is plain data: no object of the project's classes."""
    if isinstance(x, dict):
        for k, v in x.items():
            assert isinstance(k, (int, str)), (path, k)
            _plain(v, f"{path}.{k}")
    elif isinstance(x, (list, tuple)):
        for i, v in enumerate(x):
            _plain(v, f"{path}[{i}]")
    else:
        assert x is None or isinstance(x, (bool, int, float, str, torch.Tensor, np.ndarray)), (path, type(x))


def _continue_from_state(make_op, cfg, frames, stop: int, threads: int = 1):
    """(a run never stopped, a run stopped after ``stop`` frames, its state pickled and loaded by a new front end)."""
    out = []
    for stopped in (False, True):
        fe = Frontend(cfg, INTR, CPU, update_op=make_op())
        res = []
        for k, f in enumerate(frames):
            if stopped and k == stop:
                state = fe.state_dict()
                assert state["version"] == STATE_VERSION
                _plain(state)
                fe = Frontend(cfg, INTR, CPU, update_op=make_op())
                fe.load_state_dict(pickle.loads(pickle.dumps(state)))
            res.append(track(fe, f, undoable=True))
        final, n = fe.finish(frames, None, threads)
        out.append((res, final, n, fe.all_keyframe_ids()))
    return out


def _assert_same(a, b):
    (ra, fa, na, ka), (rb, fb, nb, kb) = a, b
    assert ka == kb and na == nb and torch.equal(fa, fb)
    for x, y in zip(ra, rb):
        assert (x.index, x.is_keyframe, x.dropped, x.mean_flow) == (y.index, y.is_keyframe, y.dropped, y.mean_flow)
        assert torch.equal(x.pose_c2w, y.pose_c2w) and list(x.window) == list(y.window)
        assert all(torch.equal(x.window[k], y.window[k]) for k in x.window)


def test_state_round_trip_continues_bit_for_bit_with_the_classical_operator():
    poses = trajectory(14)
    frames = frames_of(poses, textured=True)
    cfg = small_cfg(filter_thresh=2.0, max_keyframe_gap=3)
    a, b = _continue_from_state(lambda: ClassicalUpdate(cfg, CPU), cfg, frames, stop=7, threads=2)
    assert len(a[3]) >= 3 and a[2] > 0
    _assert_same(a, b)


def test_state_round_trip_continues_bit_for_bit_with_the_droid_operator():
    poses = trajectory(9)
    frames = frames_of(poses, textured=True)
    cfg = small_cfg(filter_thresh=1e9, max_keyframe_gap=2, iters1=2, iters2=1)
    torch.manual_seed(0)
    net = DroidNet(NetSize(base_dim=8, feature_dim=16, context_dim=16, corr_dim=16, flow_dim=8, corr_levels=2,
                           corr_radius=2)).eval()
    a, b = _continue_from_state(lambda: DroidUpdate(cfg, CPU, net), cfg, frames, stop=5)
    assert len(a[3]) >= 3
    _assert_same(a, b)


def test_a_state_of_another_version_is_refused_in_one_line():
    poses = trajectory(4)
    fe = Frontend(small_cfg(), INTR, CPU, update_op=OracleUpdate(poses))
    for f in frames_of(poses):
        track(fe, f)
    state = fe.state_dict()
    state["version"] = STATE_VERSION + 1
    fresh = Frontend(small_cfg(), INTR, CPU, update_op=OracleUpdate(poses))
    with pytest.raises(ValueError) as e:
        fresh.load_state_dict(state)
    msg = str(e.value)
    assert "\n" not in msg and f"version {STATE_VERSION + 1}" in msg and f"version {STATE_VERSION})" in msg
    assert fresh.frame_indices() == []
