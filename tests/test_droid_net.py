"""The DROID network: strict checkpoint loading (with droid.pth's quirks), shapes, lookup, DroidUpdate."""
import pytest
import torch
import torch.nn.functional as F

from dgslam.frontend.config import FrontendConfig
from dgslam.frontend.operators.droid import DroidUpdate, coords_grid
from dgslam.frontend.network import (
    CheckpointError,
    CorrPyramid,
    DroidNet,
    load_droid_checkpoint,
    upsample_convex,
)
from dgslam.frontend.network.corr import correlation_volume, corr_lookup_reference
from dgslam.frontend.operators import UpdateOperator, make_update_operator


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def assert_near(a, b, atol=1e-5, rtol=1e-5):
    """allclose with the worst difference in the message (torch.testing's import is slow)."""
    assert a.shape == b.shape, (a.shape, b.shape)
    diff = (a - b).abs()
    assert torch.all(diff <= atol + rtol * b.abs()), f"max |a - b| = {float(diff.max()):.3g}"

H, W = 48, 64
h, w = H // 8, W // 8


def _net(seed=0):
    torch.manual_seed(seed)
    return DroidNet().eval()


def _published_style_checkpoint(net: DroidNet, path, seed=1):
    """What droid.pth looks like: 'module.' prefix, update heads saved with 3 output channels."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for k, v in net.state_dict().items():
        if k in ("update.weight.2.weight", "update.weight.2.bias", "update.delta.2.weight", "update.delta.2.bias"):
            v = torch.cat([v, torch.randn((1,) + tuple(v.shape[1:]), generator=g)], 0)
        sd["module." + k] = v.clone()
    torch.save(sd, path)
    return sd


def _images(seed=0):
    g = torch.Generator().manual_seed(seed)
    base = F.avg_pool2d(torch.rand(1, 3, H + 8, W + 8, generator=g), 3, 1, 1)[0]
    a = base[:, 4 : 4 + H, 4 : 4 + W]
    b = base[:, 4 : 4 + H, 6 : 6 + W]  # shifted 2 px
    return a.contiguous(), b.contiguous()


def test_checkpoint_with_published_quirks_loads_strictly(tmp_path):
    src = _net(0)
    path = tmp_path / "droid.pth"
    raw = _published_style_checkpoint(src, path)
    assert raw["module.update.weight.2.weight"].shape[0] == 3
    net = load_droid_checkpoint(path, torch.device("cpu"))
    for k, v in src.state_dict().items():
        assert torch.equal(net.state_dict()[k], v), k
    assert not net.training


def test_checkpoint_key_errors_name_the_key(tmp_path):
    src = _net(0)
    sd = {"module." + k: v for k, v in src.state_dict().items()}
    bad = dict(sd)
    del bad["module.update.gru.convz.weight"]
    torch.save(bad, tmp_path / "missing.pth")
    with pytest.raises(CheckpointError, match=r"missing keys.*update\.gru\.convz\.weight") as e:
        load_droid_checkpoint(tmp_path / "missing.pth", torch.device("cpu"))
    assert "missing.pth" in str(e.value)
    extra = dict(sd)
    extra["module.update.extra_head.weight"] = torch.zeros(3)
    torch.save(extra, tmp_path / "extra.pth")
    with pytest.raises(CheckpointError, match=r"unexpected keys.*update\.extra_head\.weight"):
        load_droid_checkpoint(tmp_path / "extra.pth", torch.device("cpu"))
    shaped = dict(sd)
    shaped["module.fnet.conv2.weight"] = torch.zeros(64, 128, 1, 1)
    torch.save(shaped, tmp_path / "shape.pth")
    with pytest.raises(CheckpointError, match=r"fnet\.conv2\.weight"):
        load_droid_checkpoint(tmp_path / "shape.pth", torch.device("cpu"))
    with pytest.raises(FileNotFoundError, match="frontend.weights"):
        load_droid_checkpoint(tmp_path / "nope.pth", torch.device("cpu"))


def test_architecture_sizes_match_droid():
    sd = DroidNet().state_dict()
    assert sum(v.numel() for v in sd.values()) == 4002565  # DROID-SLAM's 4.0M parameters
    assert sd["update.corr_encoder.0.weight"].shape == (128, 196, 1, 1)
    assert sd["update.flow_encoder.0.weight"].shape == (128, 4, 7, 7)
    assert sd["update.gru.convz.weight"].shape == (128, 128 + 128 + 128 + 64, 3, 3)
    assert sd["update.agg.upmask.0.weight"].shape == (576, 128, 1, 1)
    assert sd["cnet.conv2.weight"].shape == (256, 128, 1, 1)
    assert sd["fnet.layer2.0.downsample.0.weight"].shape == (64, 32, 1, 1)


def test_forward_shapes_and_ranges():
    net = _net(0)
    a, b = _images()
    with torch.no_grad():
        fmap, hid, inp = net.extract_features(torch.stack([a, b]))
    assert fmap.shape == (2, 128, h, w) and hid.shape == (2, 128, h, w) and inp.shape == (2, 128, h, w)
    assert hid.abs().max() <= 1 and inp.min() >= 0
    op = DroidUpdate(FrontendConfig(), torch.device("cpu"), net)
    assert isinstance(op, UpdateOperator)
    op.add_frame(0, a, None)
    op.add_frame(1, b, None)
    op.add_frame(2, a.flip(-1), None)
    ii, jj = torch.tensor([0, 1, 0, 2]), torch.tensor([1, 0, 2, 0])
    coords = coords_grid(h, w)[None].expand(4, h, w, 2).clone()
    valid = torch.ones(4, h, w, dtype=torch.bool)
    rev = op.update(ii, jj, coords, valid)
    assert rev.target.shape == (4, h, w, 2) and rev.weight.shape == (4, h, w, 2)
    assert (rev.weight >= 0).all() and (rev.weight <= 1).all()
    assert rev.damping.shape == (3, h, w) and (rev.damping > 0).all()
    assert rev.damping_frames.tolist() == [0, 1, 2]
    assert op.last_upmask.shape == (3, 8 * 8 * 9, h, w)
    # the hidden state persists: a second step on the same edges differs from the first
    rev2 = op.update(ii, jj, coords, valid)
    assert not torch.allclose(rev.target, rev2.target)
    # and a fresh operator replays the first step exactly (deterministic)
    op2 = DroidUpdate(FrontendConfig(), torch.device("cpu"), net)
    for i, img in enumerate([a, b, a.flip(-1)]):
        op2.add_frame(i, img, None)
    assert_near(op2.update(ii, jj, coords, valid).target, rev.target)
    op.drop_edges(torch.tensor([0]), torch.tensor([1]))
    assert (0, 1) not in op._pairs and (1, 0) in op._pairs
    op.remove_frame(2)
    assert set(op._pairs) == {(1, 0)}
    assert op.mean_flow(0, 1) >= 0.0
    # the motion filter's static weight (frontend.filter_static): uniform = unweighted; a region = its cells' mean
    full = op.mean_flow(0, 1)
    assert abs(op.mean_flow(0, 1, weight=torch.full((h, w), 0.5)) - full) < 1e-5 * max(full, 1.0)
    left, right = torch.zeros(h, w), torch.zeros(h, w)
    left[:, : w // 2], right[:, w // 2:] = 1.0, 1.0
    halves = (op.mean_flow(0, 1, weight=left) + op.mean_flow(0, 1, weight=right)) / 2
    assert abs(halves - full) < 1e-5 * max(full, 1.0)
    up = upsample_convex(torch.ones(3, h, w, 1), op.last_upmask)
    assert up.shape == (3, H, W, 1)
    assert_near(up[:, 8:-8, 8:-8], torch.ones_like(up[:, 8:-8, 8:-8]))


def test_corr_lookup_matches_droid_kernel_reference():
    g = torch.Generator().manual_seed(0)
    f1 = torch.randn(2, 16, 6, 8, generator=g, dtype=torch.float64)
    f2 = torch.randn(2, 16, 6, 8, generator=g, dtype=torch.float64)
    coords = coords_grid(6, 8, dtype=torch.float64)[None] + 2.5 * torch.randn(2, 6, 8, 2, generator=g, dtype=torch.float64)
    pyr = CorrPyramid(f1, f2, num_levels=2, radius=3)
    got = pyr(coords)  # [2, 98, 6, 8]
    vol = correlation_volume(f1, f2)
    ref0 = corr_lookup_reference(vol[1], coords[1], 3)
    vol1 = F.avg_pool2d(vol[1].reshape(48, 1, 6, 8), 2, 2).reshape(6, 8, 3, 4)
    ref1 = corr_lookup_reference(vol1, coords[1] / 2, 3)
    assert_near(got[1, :49], ref0)
    assert_near(got[1, 49:], ref1)
    # the centre tap at an integer target is the plain dot product / 16
    c = coords_grid(6, 8, dtype=torch.float64)[None].expand(2, 6, 8, 2)
    centre = pyr(c)[:, 24]
    assert_near(centre, (f1 * f2).sum(1) / 16.0)
    sub = pyr.select(torch.tensor([1]))
    assert_near(sub(coords[1:]), got[1:])


def test_factory_builds_droid_update_from_weights(tmp_path):
    _published_style_checkpoint(_net(0), tmp_path / "droid.pth")
    cfg = FrontendConfig()
    cfg.weights = str(tmp_path / "droid.pth")
    op = make_update_operator(cfg, torch.device("cpu"))
    assert isinstance(op, DroidUpdate)
