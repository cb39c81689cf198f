"""GaussianMap: activations, Adam state surgery on add/remove, torch save/load, 3DGS PLY round trip, SH."""
from __future__ import annotations

import struct

import numpy as np
import pytest
import torch

from dgslam.gaussians import PARAM_NAMES, GaussianMap, eval_sh, rgb_to_sh_dc, sh_dc_to_rgb, sh_to_color
from dgslam.gaussians.ply import ply_property_names
from dgslam.geometry import se3

LRS = {"means": 1e-2, "log_scales": 1e-2, "quats": 1e-2, "opacity_logits": 1e-2, "sh_dc": 1e-2, "sh_rest": 1e-3}


def _random_map(n: int, seed: int = 0) -> GaussianMap:
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g)  # noqa: E731
    return GaussianMap(r(n, 3), r(n, 3) * 0.3 - 3, r(n, 4), r(n), r(n, 1, 3), r(n, 15, 3) * 0.1)


def _step(gmap: GaussianMap, opt, seed: int):
    g = torch.Generator().manual_seed(seed)
    opt.zero_grad()
    loss = sum((p * torch.randn(p.shape, generator=g)).sum() ** 2 for p in gmap.parameters())
    loss.backward()
    opt.step()


def test_activations_and_from_points():
    pts = torch.rand(5, 3)
    rgb = torch.rand(5, 3)
    gm = GaussianMap.from_points(pts, rgb, scale=0.03, opacity=0.2)
    assert torch.allclose(gm.scales, torch.full((5, 3), 0.03))
    assert torch.allclose(gm.opacities, torch.full((5,), 0.2))
    assert torch.allclose(gm.rotations, torch.tensor([0.0, 0, 0, 1]).expand(5, 4))
    assert gm.sh.shape == (5, 16, 3)
    assert torch.allclose(sh_dc_to_rgb(gm.sh_dc[:, 0]), rgb, atol=1e-6)
    # DC-only colour is independent of the view direction and reproduces rgb
    d = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    assert torch.allclose(sh_to_color(gm.sh, d, 3), rgb, atol=1e-6)
    with pytest.raises(ValueError, match="log_scales"):
        GaussianMap(torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros(2, 4), torch.zeros(2), torch.zeros(2, 1, 3))


def test_adam_state_survives_remove_and_add():
    gm = _random_map(10)
    opt = gm.make_optimizer(LRS)
    for i in range(3):
        _step(gm, opt, i)
    before = {k: {s: opt.state[gm.param(k)][s].clone() for s in ("exp_avg", "exp_avg_sq")} for k in PARAM_NAMES}
    steps = {k: opt.state[gm.param(k)]["step"].clone() for k in PARAM_NAMES}
    vals = {k: gm.param(k).detach().clone() for k in PARAM_NAMES}

    remove = torch.zeros(10, dtype=torch.bool)
    remove[[1, 4, 7]] = True
    gm.remove(remove)
    assert len(gm) == 7
    keep = ~remove
    for k in PARAM_NAMES:
        p = gm.param(k)
        assert any(p is q for grp in opt.param_groups for q in grp["params"])  # the optimizer holds the new tensor
        assert len(opt.state) == len(PARAM_NAMES)  # no stale entries for the old tensors
        assert torch.equal(p.detach(), vals[k][keep])
        for s in ("exp_avg", "exp_avg_sq"):
            assert torch.equal(opt.state[p][s], before[k][s][keep])
        assert torch.equal(opt.state[p]["step"], steps[k])

    new = _random_map(4, seed=5)
    gm.add(**{k: new.param(k).detach() for k in PARAM_NAMES})
    assert len(gm) == 11
    for k in PARAM_NAMES:
        st = opt.state[gm.param(k)]
        for s in ("exp_avg", "exp_avg_sq"):
            assert torch.equal(st[s][:7], before[k][s][keep])
            assert (st[s][7:] == 0).all()
    groups = {g["name"]: g["lr"] for g in opt.param_groups}
    assert groups == LRS
    # Optimising still works and updates the new rows.
    old_new_rows = gm.means.detach()[7:].clone()
    _step(gm, opt, 9)
    assert not torch.equal(gm.means.detach()[7:], old_new_rows)
    gm.set_lr("means", 5e-4)
    assert {g["name"]: g["lr"] for g in opt.param_groups}["means"] == 5e-4


def test_adam_step_after_surgery_matches_fresh_rows():
    """A kept row evolves exactly as if it had never had neighbours removed (Adam is per element)."""
    gm = _random_map(6, seed=1)
    twin = GaussianMap(**{k: gm.param(k).detach()[[0, 2, 5]] for k in PARAM_NAMES})
    opt, opt_t = gm.make_optimizer(LRS), twin.make_optimizer(LRS)
    for i in range(2):
        opt.zero_grad(), opt_t.zero_grad()
        (gm.means[[0, 2, 5]] ** 2).sum().backward(), (twin.means**2).sum().backward()
        opt.step(), opt_t.step()
    gm.keep(torch.tensor([True, False, True, False, False, True]))
    for _ in range(2):
        opt.zero_grad(), opt_t.zero_grad()
        (gm.means**2).sum().backward(), (twin.means**2).sum().backward()
        opt.step(), opt_t.step()
    assert torch.allclose(gm.means, twin.means, atol=1e-7)


def test_keep_rejects_bad_mask():
    gm = _random_map(4)
    with pytest.raises(ValueError, match="bool mask"):
        gm.keep(torch.tensor([0, 1]))


def test_save_load_roundtrip(tmp_path):
    gm = _random_map(9, seed=3)
    opt = gm.make_optimizer(LRS)
    _step(gm, opt, 0)
    gm.save(tmp_path / "m.pt", include_optimizer=True)
    back = GaussianMap.load(tmp_path / "m.pt")
    for k in PARAM_NAMES:
        assert torch.equal(back.param(k).detach(), gm.param(k).detach())
    assert back.loaded_optimizer_state is not None
    assert not list(tmp_path.glob(".*tmp"))  # atomic: no temp files left behind
    with pytest.raises(FileNotFoundError):
        GaussianMap.load(tmp_path / "nope.pt")


def test_ply_roundtrip_and_layout(tmp_path):
    gm = _random_map(13, seed=4)
    path = tmp_path / "map.ply"
    gm.export_ply(path)
    back = GaussianMap.import_ply(path)
    for k in PARAM_NAMES:
        assert torch.equal(back.param(k).detach(), gm.param(k).detach()), k
    # Independent check of the binary layout: parse the header and the first vertex by hand.
    raw = path.read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    lines = head.decode().splitlines()
    assert lines[1] == "format binary_little_endian 1.0" and lines[2] == "element vertex 13"
    props = [ln.split()[2] for ln in lines if ln.startswith("property float")]
    assert props == ply_property_names() and len(props) == 62
    assert len(body) == 13 * 62 * 4
    v0 = struct.unpack("<62f", body[: 62 * 4])
    f = dict(zip(props, v0))
    q = gm.quats[0].detach()
    assert np.allclose([f["rot_0"], f["rot_1"], f["rot_2"], f["rot_3"]], [q[3], q[0], q[1], q[2]])  # w, x, y, z
    # f_rest channel-major: f_rest_{c*15 + k} = sh_rest[k, c]
    sr = gm.sh_rest[0].detach()
    assert np.isclose(f["f_rest_0"], sr[0, 0]) and np.isclose(f["f_rest_15"], sr[0, 1]) and np.isclose(f["f_rest_31"], sr[1, 2])
    assert np.isclose(f["opacity"], gm.opacity_logits[0].item()) and np.isclose(f["scale_2"], gm.log_scales[0, 2].item())
    assert (f["nx"], f["ny"], f["nz"]) == (0.0, 0.0, 0.0)


def test_ply_lower_degree_and_extra_properties(tmp_path):
    """A degree-1 file with an extra property and another order reads with zero-padded SH."""
    n = 3
    names = ["x", "y", "z", "opacity", "extra"] + [f"f_dc_{i}" for i in range(3)] + [f"f_rest_{i}" for i in range(9)]
    names += [f"scale_{i}" for i in range(3)] + [f"rot_{i}" for i in range(4)]
    data = np.arange(n * len(names), dtype="<f4").reshape(n, len(names))
    header = f"ply\nformat binary_little_endian 1.0\ncomment test\nelement vertex {n}\n"
    header += "".join(f"property float {k}\n" for k in names) + "end_header\n"
    p = tmp_path / "d1.ply"
    p.write_bytes(header.encode() + data.tobytes())
    gm = GaussianMap.import_ply(p)
    col = {k: i for i, k in enumerate(names)}
    assert torch.allclose(gm.sh_rest[:, 3:], torch.zeros(n, 12, 3))
    assert gm.sh_rest[1, 2, 1].item() == data[1, col["f_rest_5"]]  # channel 1 (G), coefficient 2
    assert gm.quats[2, 3].item() == data[2, col["rot_0"]]
    bad = tmp_path / "bad.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 0\nend_header\n")
    with pytest.raises(ValueError, match="binary only"):
        GaussianMap.import_ply(bad)


def test_sh_matches_direct_formula():
    """Degree-1 SH against the closed form, and linearity in the coefficients."""
    d = torch.nn.functional.normalize(torch.randn(20, 3, dtype=torch.float64), dim=-1)
    sh = torch.zeros(20, 16, 3, dtype=torch.float64)
    sh[:, 2, 0] = 1.0  # Y_1^0 ~ z
    assert torch.allclose(eval_sh(sh, d, 1)[:, 0], 0.4886025119029199 * d[:, 2])
    a, b = torch.randn(20, 16, 3, dtype=torch.float64), torch.randn(20, 16, 3, dtype=torch.float64)
    assert torch.allclose(eval_sh(a + 2 * b, d, 3), eval_sh(a, d, 3) + 2 * eval_sh(b, d, 3))
    # Orthonormality of the real SH basis (Monte-Carlo on the sphere is slow; use a fine quadrature instead).
    from dgslam.gaussians.sh import sh_basis

    th, ph = torch.meshgrid(torch.linspace(0, torch.pi, 200, dtype=torch.float64), torch.linspace(0, 2 * torch.pi, 400, dtype=torch.float64), indexing="ij")
    dirs = torch.stack([th.sin() * ph.cos(), th.sin() * ph.sin(), th.cos()], -1).reshape(-1, 3)
    w = (th.sin() * (torch.pi / 199) * (2 * torch.pi / 399)).reshape(-1, 1)
    Y = sh_basis(dirs, 3)
    gram = (Y * w).T @ Y
    assert torch.allclose(gram, torch.eye(16, dtype=torch.float64), atol=2e-2)
    assert torch.allclose(rgb_to_sh_dc(sh_dc_to_rgb(a[:, 0])), a[:, 0])


def test_quaternion_convention_is_xyzw():
    q = se3.rotmat_to_quat(se3.so3_exp(torch.tensor([0.0, 0.0, 0.5])))  # xyzw
    gm = GaussianMap(torch.zeros(1, 3), torch.zeros(1, 3), q[None], torch.zeros(1), torch.zeros(1, 1, 3))
    assert torch.allclose(gm.rotations[0], q)
