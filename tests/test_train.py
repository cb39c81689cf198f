"""Training the update operator (dgslam/train): the data stream's determinism, the differentiable BA against finite
differences, a ``configs/train/tiny.yaml`` run that lowers the training loss and writes a checkpoint the front end
loads strictly and runs, and a resumed run that continues the same schedule to the same weights."""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch

from dgslam.config import load_typed
from dgslam.train.config import TrainConfig

ROOT = Path(__file__).resolve().parents[1]
TINY = ROOT / "configs" / "train" / "tiny.yaml"


def _cfg(tmp: Path, *extra: str) -> TrainConfig:
    return load_typed(TrainConfig, TINY, [f"data.cache_dir={tmp / 'cache'}", "threads=1", *extra])


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("train_cache")


def test_clip_stream_is_a_function_of_the_seed(cache):
    from dgslam.train.data import ClipDataset, load_sequences

    cfg = _cfg(cache)
    entries = load_sequences(cfg.data, "train")
    a = ClipDataset(entries, 4, 2, 6, seed=0)
    b = ClipDataset(load_sequences(cfg.data, "train"), 4, 2, 6, seed=0)
    c = ClipDataset(entries, 4, 2, 6, seed=1)
    for k in range(6):
        x, y = a[k], b[k]
        assert torch.equal(x["images"], y["images"]) and torch.equal(x["frames"], y["frames"])
        assert torch.equal(x["dynamic"], y["dynamic"]) and torch.equal(x["poses"], y["poses"])
        gaps = np.diff(x["frames"].numpy())
        assert len(set(gaps)) == 1 and 1 <= gaps[0] <= 2  # clip_len frames, one gap in [1, max_gap]
    assert any(not torch.equal(a[k]["frames"], c[k]["frames"]) for k in range(6))
    assert a[0]["dynamic"].any()  # the synthetic clips carry their moving objects
    with pytest.raises(ValueError, match="both training and validation"):
        load_sequences(_cfg(cache, "data.val_seeds=[0]").data, "val")


def test_flow_walk_draws_frames_whose_motion_is_in_range(cache):
    """With flow_max > 0 each next clip frame moves from the current one by a mean induced flow in [flow_min,
    flow_max] whenever some candidate does; the table itself is checked against a per-pixel reprojection."""
    from dgslam.train.data import ClipDataset, load_sequences, sequence_flow_table

    cfg = _cfg(cache)
    entries = load_sequences(cfg.data, "train")
    e = entries[0]
    table = sequence_flow_table(e, 6)
    # brute force for one pair: every cell centre back-projected with its sensor depth, moved, projected
    i, g = 3, 5
    fi = e.seq[i]
    H, W = fi.depth.shape
    intr = e.seq.intrinsics
    P = np.asarray(e.seq.ground_truth.poses)
    T = np.linalg.inv(P[i + g]) @ P[i]
    flows = []
    for r in range(H // 8):
        for c in range(W // 8):
            z = float(fi.depth[8 * r + 4, 8 * c + 4])
            if z <= 0:
                continue
            u, v = 8 * c + 3.5, 8 * r + 3.5
            X = np.array([(u - intr.cx) / intr.fx * z, (v - intr.cy) / intr.fy * z, z])
            Y = T[:3, :3] @ X + T[:3, 3]
            pu, pv = intr.fx * Y[0] / Y[2] + intr.cx, intr.fy * Y[1] / Y[2] + intr.cy
            if Y[2] > 0.1 and 0 <= pu <= W - 1 and 0 <= pv <= H - 1:
                flows.append(np.hypot(pu - u, pv - v))
    assert table[i, g - 1] == pytest.approx(np.mean(flows), rel=1e-4)
    assert np.isnan(table[len(e.seq) - 1]).all()
    lo, hi = float(np.nanquantile(table, 0.4)), float(np.nanquantile(table, 0.8))
    ds = ClipDataset(entries, 4, 6, 12, seed=0, flow_min=lo, flow_max=hi)
    ds2 = ClipDataset(entries, 4, 6, 12, seed=0, flow_min=lo, flow_max=hi)
    in_range = 0
    for k in range(12):
        s, ids = ds.draw(k)
        assert np.array_equal(ids, ds2.draw(k)[1])
        assert np.all(np.diff(ids) >= 1) and np.all(np.diff(ids) <= 6)
        for a, b in zip(ids[:-1], ids[1:]):
            row = table[a]
            f = row[b - a - 1]
            if np.any((row >= lo) & (row <= hi)):
                assert lo <= f <= hi
                in_range += 1
    assert in_range > 0
    with pytest.raises(ValueError, match="flow_min"):
        ClipDataset(entries, 4, 6, 2, flow_min=3.0, flow_max=1.0)


def test_near_truth_starts_leave_the_clip_stream_alone(cache):
    """``start_near_truth`` moves where the unroll starts, not which clips are drawn: 0 starts every frame at frame
    0's pose; 1 starts frame 0 exact and the others off the truth by twists of about ``start_noise_*``."""
    from dgslam.geometry import se3
    from dgslam.train.data import ClipDataset, load_sequences

    entries = load_sequences(_cfg(cache).data, "train")
    plain = ClipDataset(entries, 4, 2, 24, seed=3)
    near = ClipDataset(entries, 4, 2, 24, seed=3, start_near_truth=1.0, start_noise_m=0.05, start_noise_deg=2.0)
    half = ClipDataset(entries, 4, 2, 24, seed=3, start_near_truth=0.5)
    t_err, r_err, n_near = [], [], 0
    for k in range(24):
        a, b, c = plain[k], near[k], half[k]
        assert torch.equal(a["frames"], b["frames"]) and torch.equal(a["frames"], c["frames"])
        assert torch.equal(a["start_poses"], a["poses"][:1].expand(4, 4, 4))
        assert torch.equal(b["start_poses"][0], b["poses"][0])
        xi = se3.se3_log(torch.linalg.inv(b["poses"][1:]) @ b["start_poses"][1:])
        t_err.append(xi[:, :3])
        r_err.append(xi[:, 3:])
        n_near += int(not torch.equal(c["start_poses"], c["poses"][:1].expand(4, 4, 4)))
        assert torch.equal(near[k]["start_poses"], b["start_poses"])  # deterministic
    t, r = torch.cat(t_err), torch.cat(r_err)
    assert float(t.std()) == pytest.approx(0.05, rel=0.3) and float(r.std()) == pytest.approx(np.deg2rad(2.0), rel=0.3)
    assert 4 <= n_near <= 20  # about half of 24


def test_the_unroll_feeds_the_network_what_the_front_end_does(cache):
    """From any start (here near the truth), the unroll's first update equals the front end's operator (DroidUpdate)
    on a new edge at the same induced coords: same hidden state, correlation, and motion features (the residual half
    zero, the last target starting at the induced coords)."""
    from dgslam.frontend.config import FrontendConfig
    from dgslam.frontend.operators.droid import DroidUpdate
    from dgslam.frontend.network.droid_net import DroidNet
    from dgslam.geometry.projective import reproject
    from dgslam.train.data import ClipDataset, load_sequences
    from dgslam.train.loop import net_size
    from dgslam.train.unroll import UnrollConfig, grid_inverse_depth, unroll

    cfg = _cfg(cache)
    torch.manual_seed(0)
    net = DroidNet(net_size(cfg)).eval()
    ds = ClipDataset(load_sequences(cfg.data, "train"), 3, 2, 2, seed=0, start_near_truth=1.0, start_noise_m=0.03)
    clip = ds[0]
    ucfg = UnrollConfig(iters=1, ba_iters=1, edge_radius=1)
    with torch.no_grad():
        un = unroll(net, clip, ucfg, torch.device("cpu"))
    N, _, H, W = clip["images"].shape
    h, w = H // 8, W // 8
    prior = grid_inverse_depth(clip["depths"].double(), h, w)
    disps = torch.where(prior > 0, prior, prior[prior > 0].mean())
    poses = torch.linalg.inv(clip["start_poses"].double())
    coords = reproject(poses, disps, un.gintr, un.ii, un.jj, min_depth=ucfg.min_depth).coords.float()
    assert float((coords - un.targets[0]).norm(dim=-1).mean()) > 0  # a real start, not the identity
    op = DroidUpdate(FrontendConfig(), torch.device("cpu"), net)
    for i in range(N):
        op.add_frame(i, clip["images"][i], None)
    rev = op.update(un.ii, un.jj, coords, torch.ones(len(un.ii), h, w, dtype=torch.bool))
    assert torch.allclose(rev.target, un.targets[0], atol=1e-4)
    assert torch.allclose(rev.weight, un.weights[0], atol=1e-5)


def test_resume_accepts_keys_added_since_at_their_defaults():
    from dgslam.config import to_dict
    from dgslam.train.loop import _differences

    new = to_dict(TrainConfig())
    old = to_dict(TrainConfig())
    del old["data"]["start_near_truth"], old["loss"]["match"]
    assert _differences(old, new, new) == []
    changed = to_dict(TrainConfig())
    changed["loss"]["match"] = 1.0
    changed["optim"]["steps"] = 5
    assert _differences(old, changed, new) == ["loss.match", "optim.steps"]


def test_match_loss_is_the_cross_entropy_at_the_true_cell():
    """The match term against a brute-force log-softmax: features of frame j are frame i's moved one cell right, so
    with peaked features every valid cell's correlation row peaks at its true cell; gradients reach the features."""
    from dgslam.frontend.network.corr import CorrPyramid
    from dgslam.geometry.projective import cell_grid
    from dgslam.train.losses import Targets, _match_loss
    from dgslam.train.unroll import Unrolled

    torch.manual_seed(0)
    h, w, C = 3, 4, 16
    fi = torch.randn(1, C, h, w) * 6
    fj = torch.roll(fi, 1, dims=3).clone()  # cell (x, y) of i is cell (x + 1, y) of j (wrapping)
    fi.requires_grad_(True)
    corr = CorrPyramid(fi, fj, 1, 1).levels[0].reshape(1, h * w, h * w)
    coords = cell_grid(h, w)[None] + torch.tensor([1.0, 0.0])
    valid = torch.ones(1, h, w, dtype=torch.bool)
    valid[0, 0, 0] = False
    tg = Targets(coords, valid, torch.zeros_like(valid), torch.eye(4)[None])
    un = Unrolled(torch.tensor([0]), torch.tensor([1]), None, [], [], [], [], [], corr=corr)
    ce, acc = _match_loss(un, tg, temperature=2.0)
    # brute force over the cells whose true cell is inside (x + 1 < w) and valid
    F_i = fi.detach()[0].reshape(C, -1).T.double() / 4
    F_j = fj[0].reshape(C, -1).T.double() / 4
    terms = []
    for y in range(h):
        for x in range(w):
            if x + 1 < w and bool(valid[0, y, x]):
                row = (F_i[y * w + x] @ F_j.T) / 2.0
                terms.append(-(row[y * w + x + 1] - torch.logsumexp(row, 0)))
    # float32 logits up to ~30 (float64 terms): the loss, a difference of two such, is good to ~1e-7 absolute (1e-5
    # relative here) and its rounding follows the CPU's SIMD path
    assert float(ce.detach()) == pytest.approx(float(torch.stack(terms).mean()), rel=1e-4)
    assert acc == 1.0
    ce.backward()
    assert fi.grad is not None and float(fi.grad.abs().sum()) > 0
    # with frame j's features unrelated, the peaks are rarely the true cells
    corr2 = CorrPyramid(fi.detach(), torch.randn(1, C, h, w) * 6, 1, 1).levels[0].reshape(1, h * w, h * w)
    un2 = Unrolled(un.ii, un.jj, None, [], [], [], [], [], corr=corr2)
    assert _match_loss(un2, tg, 2.0)[1] < 0.5


def test_dense_ba_gradients_match_finite_differences():
    from dgslam.frontend.ba import BAParams, dense_ba
    from dgslam.geometry import se3
    from dgslam.geometry.camera import Intrinsics
    from dgslam.geometry.projective import reproject

    torch.manual_seed(0)
    N, h, w = 3, 4, 5
    intr = Intrinsics(fx=5.0, fy=5.0, cx=2.0, cy=1.5, width=w, height=h)
    poses = torch.stack([se3.se3_exp(0.05 * torch.randn(6, dtype=torch.float64)) for _ in range(N)])
    disps = 0.5 + 0.3 * torch.rand(N, h, w, dtype=torch.float64)
    ii, jj = torch.tensor([0, 1, 1, 2, 0, 2]), torch.tensor([1, 0, 2, 1, 2, 0])
    coords = reproject(poses, disps, intr, ii, jj).coords
    target = (coords + 0.1 * torch.randn_like(coords)).detach().requires_grad_(True)
    weight = (0.5 + 0.5 * torch.rand(len(ii), h, w, 2, dtype=torch.float64)).requires_grad_(True)
    eta = (0.01 + 0.01 * torch.rand(N, h, w, dtype=torch.float64)).requires_grad_(True)
    prior = 0.6 * torch.ones(N, h, w, dtype=torch.float64)
    fixed = torch.tensor([True, False, False])

    def f(t, wt, et):
        P, D = dense_ba(poses, disps, intr, ii, jj, t, wt, fixed, BAParams(prior_weight=0.1), iters=2,
                        disp_prior=prior, eta=et)
        return P[1:, :3, :], D

    assert torch.autograd.gradcheck(f, (target, weight, eta), eps=1e-6, atol=1e-5)


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_tiny_run_learns_and_its_checkpoint_drives_the_front_end(cache, tmp_path):
    from dgslam.data.frame import Frame
    from dgslam.frontend.config import FrontendConfig
    from dgslam.frontend.operators.droid import DroidUpdate
    from dgslam.frontend.frontend import Frontend
    from dgslam.frontend.network.checkpoint import load_droid_checkpoint
    from dgslam.frontend.network.droid_net import NetSize
    from dgslam.train.data import load_sequences
    from dgslam.train.loop import train

    cfg = _cfg(cache)
    out = tmp_path / "run"
    val = train(cfg, out, progress=False, command="test")
    rows = _rows(out / "train_log.csv")
    assert len(rows) == cfg.optim.steps // cfg.log_every
    first, last = float(rows[0]["loss"]), np.mean([float(r["loss"]) for r in rows[-2:]])
    assert last < 0.7 * first, (first, last)  # a real decrease, not noise
    assert float(rows[-1]["epe"]) < float(rows[0]["epe"])
    assert np.isfinite(val["epe"]) and np.isfinite(val["ate_cm"])
    ck = torch.load(out / "model.pth", weights_only=True)
    assert ck["net_size"]["context_dim"] == cfg.model.context_dim and ck["command"] == "test"
    assert sorted(p.name for p in out.glob("step_*.pth")) == ["step_000020.pth", "step_000040.pth"]
    # the front end loads every checkpoint strictly, at the size recorded in it, and tracks with it
    for name in ("model.pth", "last.pth", "step_000020.pth"):
        net = load_droid_checkpoint(out / name, torch.device("cpu"))
        assert net.size == NetSize(**ck["net_size"])
    fcfg = FrontendConfig(weights=str(out / "model.pth"), filter_thresh=0.5, keyframe_thresh=0.1, iters1=2, iters2=1,
                          frontend_window=5, max_factors=12)
    seq = load_sequences(cfg.data, "train")[0].seq
    op = DroidUpdate.from_checkpoint(fcfg, out / "model.pth", torch.device("cpu"))
    fe = Frontend(fcfg, seq.intrinsics, torch.device("cpu"), update_op=op)
    for k in range(8):
        f = seq[k]
        if fe.track(Frame(k, f.timestamp, f.rgb, f.depth, f.intrinsics)).needs_mask:
            fe.complete_keyframe(k, None)
    poses, _ = fe.finish(None, None, 1)
    assert poses.shape == (8, 4, 4) and torch.isfinite(poses).all()


@pytest.mark.slow
def test_resume_continues_the_same_schedule(cache, tmp_path):
    from dgslam.train.loop import TrainError, train

    cfg = _cfg(cache, "optim.steps=12", "checkpoint_every=6", "log_every=3", "val_clips=1")
    whole = tmp_path / "whole"
    train(cfg, whole, progress=False)
    part = tmp_path / "part"
    train(cfg, part, progress=False, stop_after=6)
    assert not (part / "model.pth").exists()
    with pytest.raises(TrainError, match="already holds"):
        train(cfg, part, progress=False)
    with pytest.raises(TrainError, match="optim.lr"):
        train(_cfg(cache, "optim.steps=12", "checkpoint_every=6", "log_every=3", "val_clips=1", "optim.lr=0.01"),
              part, resume=True, progress=False)
    train(cfg, part, resume=True, progress=False)
    a = torch.load(whole / "model.pth", weights_only=True)["model"]
    b = torch.load(part / "model.pth", weights_only=True)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)
    ra, rb = _rows(whole / "train_log.csv"), _rows(part / "train_log.csv")
    assert [r["step"] for r in ra] == [r["step"] for r in rb]
    assert [float(r["lr"]) for r in ra] == pytest.approx([float(r["lr"]) for r in rb], rel=1e-9)
    with pytest.raises(TrainError, match="no checkpoint"):
        train(cfg, tmp_path / "none", resume=True, progress=False)
