"""The coarse-tracking driver with an oracle update operator (ground-truth correspondences)."""
import numpy as np
import torch

from dgslam.frontend.frontend import Frontend
from dgslam.frontend.interface import KeyframeUpdate
from dgslam.frontend.trajectory_filler import resolve_pose
from dgslam.geometry import se3
from dgslam.geometry.projective import cell_grid
from frontend_scene import H, INTR, W, OracleUpdate, depth_of as _depth, frames_of as _frames, small_cfg as _cfg, track
from frontend_scene import trajectory as _trajectory


def _run(cfg, op, frames, masks=None):
    fe = Frontend(cfg, INTR, torch.device("cpu"), update_op=op)
    results = [track(fe, f, None if masks is None else masks[k]) for k, f in enumerate(frames)]
    return fe, results, fe.finish(None, None, 1)[0]


def _max_err(est, poses):
    gt = torch.as_tensor(np.stack(poses))
    return float((est[:, :3, 3] - gt[:, :3, 3]).norm(dim=-1).max())


def test_frontend_recovers_trajectory_with_oracle_flow():
    poses = _trajectory(14)
    frames = _frames(poses)
    fe, results, est = _run(_cfg(), OracleUpdate(poses), frames)
    assert est.shape == (14, 4, 4)
    assert torch.equal(est[0], torch.eye(4, dtype=torch.float64))
    kfs = [r.index for r in results if r.is_keyframe]
    assert 3 <= len(fe.all_keyframe_ids()) <= len(kfs) < 14  # the motion filter skipped some frames
    assert _max_err(est, poses) < 2e-3
    # the online pose of a keyframe equals its keyframe pose; depth of a keyframe is metric
    k = fe.keyframe_ids()[-1]
    torch.testing.assert_close(fe.keyframe_pose(k), est[fe.frame_indices().index(k)])
    true_depth = torch.as_tensor(_depth(poses[k], INTR.scaled(W // 8, H // 8), H // 8, W // 8))
    torch.testing.assert_close(fe.keyframe_depth(k), true_depth, rtol=0.05, atol=0.0)
    e = fe.edges()
    assert e.target.shape == (e.ii.numel(), H // 8, W // 8, 2) and e.weight.shape == e.target.shape


def test_max_new_pairs_bounds_the_pairs_a_keyframe_adds():
    poses = _trajectory(16)
    frames = _frames(poses)
    cfg = _cfg(frontend_window=12, frontend_thresh=50.0, proximity_sources=4, max_factors=60, max_age=1000,
               frontend_radius=1, frontend_nms=0, filter_thresh=0.5, max_keyframe_gap=2, keyframe_thresh=0.0)

    def added(budget):
        fe = Frontend(_cfg(**{**vars(cfg), "max_new_pairs": budget}), INTR, torch.device("cpu"),
                      update_op=OracleUpdate(poses))
        per_kf = []
        orig = fe.ba.propose_edges

        def propose(op):
            before = {frozenset(p) for p in fe.graph.pairs()}
            orig(op)
            new = {frozenset(p) for p in fe.graph.pairs()} - before
            newest = fe.window.order[-1]
            radius = set(fe.window.order[-2 - cfg.frontend_radius:-1])
            per_kf.append(sum(1 for p in new if not (newest in p and (set(p) - {newest}) <= radius)))

        fe.ba.propose_edges = propose
        for f in frames:
            track(fe, f)
        return per_kf, fe.finish(None, None, 1)[0]

    free, _ = added(-1)
    assert max(free) >= 3  # the proposal adds proximity pairs beyond the new keyframe's neighbours
    for budget in (0, 2):
        bounded, est = added(budget)
        assert len(bounded) >= 6 and max(bounded) <= budget
        assert _max_err(est, poses) < 2e-3  # exact flow: fewer edges still track


def test_frontend_is_deterministic():
    poses = _trajectory(10)
    frames = _frames(poses)
    a = _run(_cfg(), OracleUpdate(poses), frames)[2]
    b = _run(_cfg(), OracleUpdate(poses), frames)[2]
    assert torch.equal(a, b)


def test_static_mask_removes_corrupted_region():
    poses = _trajectory(10)
    frames = _frames(poses)
    box = (1, 5, 2, 7)  # grid cells of a "moving object" whose flow is garbage
    masks = []
    for _ in frames:
        m = torch.ones(H, W)
        m[box[0] * 8 : box[1] * 8, box[2] * 8 : box[3] * 8] = 0
        masks.append(m)
    cfg = _cfg(mask_target_frame=False)
    clean = _run(cfg, OracleUpdate(poses), frames, masks)[2]
    masked = _run(cfg, OracleUpdate(poses, corrupt_box=box), frames, masks)[2]
    unmasked = _run(cfg, OracleUpdate(poses, corrupt_box=box), frames)[2]
    torch.testing.assert_close(masked, clean, rtol=0, atol=1e-9)
    assert _max_err(masked, poses) < 3e-3
    assert _max_err(unmasked, poses) > 5 * _max_err(masked, poses)


def test_apply_pose_and_global_ba():
    poses = _trajectory(12)
    frames = _frames(poses)
    fe, _, est = _run(_cfg(global_ba=True, global_ba_rounds=2), OracleUpdate(poses), frames)
    assert _max_err(est, poses) < 2e-3
    k = fe.keyframe_ids()[-1]
    T = fe.keyframe_pose(k).clone()
    T[0, 3] += 0.5
    fe.apply(KeyframeUpdate(k, pose_c2w=T))
    torch.testing.assert_close(fe.keyframe_pose(k), T)


def test_max_keyframe_gap_forces_keyframes():
    """With a motion filter that never fires, keyframes come every max_keyframe_gap frames (0: only the first)."""
    poses = _trajectory(14)
    frames = _frames(poses)
    _, res_gap, est = _run(_cfg(filter_thresh=1e9, max_keyframe_gap=4), OracleUpdate(poses), frames)
    assert [r.index for r in res_gap if r.is_keyframe] == [0, 4, 8, 12]
    assert _max_err(est, poses) < 2e-3
    _, res_none, _ = _run(_cfg(filter_thresh=1e9, max_keyframe_gap=0), OracleUpdate(poses), frames)
    assert [r.index for r in res_none if r.is_keyframe] == [0]


def test_refill_re_places_non_keyframes():
    """A spoiled online placement is repaired by the second pass against the final keyframe poses."""
    poses = _trajectory(14)
    frames = _frames(poses)
    fe = Frontend(_cfg(), INTR, torch.device("cpu"), update_op=OracleUpdate(poses))
    results = [track(fe, f) for f in frames]
    non_kf = [r.index for r in results if not r.is_keyframe and r.index not in fe.all_keyframe_ids()]
    assert non_kf
    bad = non_kf[len(non_kf) // 2]
    spoil = se3.se3_exp(torch.tensor([0.03, -0.02, 0.01, 0.0, 0.02, 0.0], dtype=torch.float64))
    fe.anchors[bad].rel_cw = spoil @ fe.anchors[bad].rel_cw
    kposes = fe.window.poses_cw()
    assert _max_err(torch.stack([se3.inverse(resolve_pose(f, kposes, fe.anchors)) for f in fe.frames]), poses) > 0.02
    est, n = fe.finish(frames, None, 1)
    assert n == len([f for f in fe.frames if f not in fe.all_keyframe_ids()])
    assert _max_err(est, poses) < 2e-3


def test_global_ba_does_not_move_a_perfectly_consistent_graph():
    """Keyframe poses and depths set to the truth, oracle flow: every residual is zero, so the global BA (proximity
    and neighbour edges over all keyframes) must leave every pose where it is. (No depth prior: the sensor depth
    averaged over a cell is not the ray-cast depth at its centre, which would be an inconsistency of its own.)"""
    poses = _trajectory(14)
    frames = _frames(poses)
    fe = Frontend(_cfg(global_ba=True, global_ba_rounds=3, depth_prior_weight=0.0), INTR, torch.device("cpu"), update_op=OracleUpdate(poses))
    for f in frames:
        track(fe, f)
    g = INTR.scaled(W // 8, H // 8)
    for k in fe.all_keyframe_ids():
        fe.window[k].pose_cw = se3.inverse(torch.as_tensor(poses[k]))
        fe.window[k].disp = torch.as_tensor(1 / _depth(poses[k], g, H // 8, W // 8))
    before = {k: fe.keyframe_pose(k).clone() for k in fe.all_keyframe_ids()}
    assert len(before) >= 3
    fe.finish(None, None, 1)
    for k, T in before.items():
        torch.testing.assert_close(fe.keyframe_pose(k), T, rtol=0, atol=1e-6)  # float32 flow targets
    # the same graph with one keyframe moved is pulled back towards the truth
    fe2 = Frontend(_cfg(global_ba=True, global_ba_rounds=3), INTR, torch.device("cpu"), update_op=OracleUpdate(poses))
    for f in frames:
        track(fe2, f)
    k = fe2.all_keyframe_ids()[len(before) // 2]
    T = fe2.keyframe_pose(k).clone()
    T[0, 3] += 0.02
    fe2.apply(KeyframeUpdate(k, pose_c2w=T))
    fe2.finish(None, None, 1)
    assert float((fe2.keyframe_pose(k)[:3, 3] - torch.as_tensor(poses[k])[:3, 3]).norm()) < 0.005


def test_pinned_keyframe_is_held_by_later_bundle_adjustments():
    poses = _trajectory(14)
    frames = _frames(poses)
    fe = Frontend(_cfg(), INTR, torch.device("cpu"), update_op=OracleUpdate(poses))
    pinned = None
    for f in frames:
        r = track(fe, f)
        if pinned is None and r.is_keyframe and f.index >= 3:
            pinned = f.index
            T = fe.keyframe_pose(pinned).clone()
            T[1, 3] += 0.01  # a pose from elsewhere (e.g. fine tracking), deliberately off by 1 cm
            fe.apply(KeyframeUpdate(pinned, pose_c2w=T))
            fe._pin_keyframe(pinned)  # the loop's tracking.write_back: pin (relocalise pins the same way)
    if pinned in fe.all_keyframe_ids():
        torch.testing.assert_close(fe.keyframe_pose(pinned), T, rtol=0, atol=0)
    else:  # dropped as redundant: the pin goes with it
        assert pinned not in fe.window.pinned


def test_undo_last_forgets_a_frame_exactly():
    """Each frame tracked, undone and tracked again gives bit for bit the trajectory of tracking it once (keyframes,
    whose BA moved the window, and non-keyframes alike)."""
    poses = _trajectory(14)
    frames = _frames(poses)
    _, res_a, a = _run(_cfg(), OracleUpdate(poses), frames)
    fe = Frontend(_cfg(), INTR, torch.device("cpu"), update_op=OracleUpdate(poses))
    kinds = set()
    for k, f in enumerate(frames):
        r = track(fe, f, undoable=True)
        if k > 0:
            kinds.add(r.is_keyframe)
            window = fe.undo_last()
            assert list(window) == fe.keyframe_ids()
            track(fe, f, undoable=True)
    assert kinds == {True, False}
    assert torch.equal(fe.finish(None, None, 1)[0], a)


def test_relocalise_restarts_from_a_given_pose():
    poses = _trajectory(14)
    frames = _frames(poses)
    fe = Frontend(_cfg(), INTR, torch.device("cpu"), update_op=OracleUpdate(poses))
    for f in frames[:6]:
        track(fe, f)
    # frames 6-8 never arrive; frame 9 is placed at its true pose by a relocaliser
    r = fe.relocalise(frames[9], torch.as_tensor(poses[9]))
    assert r.is_keyframe and not r.needs_mask and 9 in fe.window.pinned and 9 in r.window
    for f in frames[10:]:
        track(fe, f)
    est, _ = fe.finish(None, None, 1)
    assert fe.frame_indices() == [0, 1, 2, 3, 4, 5, 9, 10, 11, 12, 13]
    assert _max_err(est, [poses[i] for i in fe.frame_indices()]) < 2e-3


class MoverFlowOracle(OracleUpdate):
    """The oracle whose motion-filter flow also sees a mover: cells in ``box`` of the source frame flow 40 px."""

    def __init__(self, poses_wc, box):
        super().__init__(poses_wc)
        self.box = box
        self.weights = []

    def mean_flow(self, a, b, weight=None):
        rep = self._true(torch.tensor([a]), torch.tensor([b]))
        mag = (rep.coords[0] - cell_grid(H // 8, W // 8, torch.float64)).norm(dim=-1) * 8
        y0, y1, x0, x1 = self.box
        mag[y0:y1, x0:x1] = 40.0
        self.weights.append(None if weight is None else weight.clone())
        w = torch.ones_like(mag) if weight is None else weight
        return float((mag * w).sum() / w.sum())


def test_motion_filter_reads_the_last_keyframes_static_cells():
    """frontend.filter_static: the filter's mean is taken over the last keyframe's static cells, so a mover the mask
    covers admits no keyframes; with filter_static false (DROID) it admits one at almost every frame."""
    poses = _trajectory(10)
    frames = _frames(poses)
    box = (1, 5, 2, 7)
    masks = []
    for _ in frames:
        m = torch.ones(H, W)
        m[box[0] * 8: box[1] * 8, box[2] * 8: box[3] * 8] = 0
        masks.append(m)
    base = dict(filter_thresh=6.0, keyframe_thresh=0.0, max_keyframe_gap=0, mask_target_frame=False)
    kfs = {}
    for on in (True, False):
        op = MoverFlowOracle(poses, box)
        fe, res, _ = _run(_cfg(filter_static=on, **base), op, frames, masks)
        kfs[on] = sum(r.is_keyframe for r in res)
        if on:  # every call got the last keyframe's cell mask: the box is zero, the rest one
            assert op.weights and all(w is not None and float(w[box[0]:box[1], box[2]:box[3]].abs().max()) == 0.0
                                      and float(w.sum()) > 0 for w in op.weights)
        else:
            assert all(w is None for w in op.weights)
    clean = sum(r.is_keyframe for r in _run(_cfg(filter_static=True, **base), OracleUpdate(poses), frames, masks)[1])
    assert kfs[True] == clean
    assert kfs[False] >= 8 > clean, (kfs, clean)


def test_start_up_ba_tracks_as_well_and_runs_only_while_the_window_is_young():
    """frontend.init_keyframes: the first keyframes end with the global BA's rounds (oracle flow: as exact as
    without), and only while the window holds 3 to init_keyframes keyframes (0: never)."""
    poses = _trajectory(14)
    frames = _frames(poses)
    for init, expect_calls in ((3, True), (0, False)):
        calls = []
        fe = Frontend(_cfg(init_keyframes=init, global_ba_rounds=2), INTR, torch.device("cpu"),
                      update_op=OracleUpdate(poses))
        inner = fe.ba.global_ba
        fe.ba.global_ba = lambda op, fe=fe, calls=calls, inner=inner: (calls.append(len(fe.window.order)), inner(op))[1]
        for f in frames:
            track(fe, f)
        est, _ = fe.finish(frames, None, 1)
        assert _max_err(est, poses) < 2e-3
        assert bool(calls) == expect_calls and all(n == 3 for n in calls)
