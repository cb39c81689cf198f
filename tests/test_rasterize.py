"""2D rasterizer: both backends against an independent float64 dense brute-force oracle.

The oracle evaluates every pixel against every Gaussian, sorts by (depth, index) and applies the render spec's rules
one Gaussian at a time (a literal transcription of the spec, no tiling, no cumprod).
"""
import math

import pytest
import torch

from dgslam.render import cpu_kernel
from dgslam.render.rasterize import rasterize

BACKENDS = ["torch", pytest.param("cpu", marks=pytest.mark.skipif(
    not cpu_kernel.cpu_kernel_available(), reason="CPU rasterizer kernel could not be built"))]


# ----------------------------------------------------------------------------------------------------------------
# Oracle and scene generator
# ----------------------------------------------------------------------------------------------------------------


def oracle(means2d, conics, colors, opacities, depths, radii, width, height, background):
    """Dense float64 reference: literally the spec, Gaussian after Gaussian, every pixel against every Gaussian."""
    f = lambda t: t.to(torch.float64)  # noqa: E731
    means2d, conics, colors, opacities, depths, background = map(
        f, (means2d, conics, colors, opacities, depths, background))
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64), torch.arange(width, dtype=torch.float64),
                          indexing="ij")
    u, v = u.reshape(-1), v.reshape(-1)
    P = u.numel()
    T = torch.ones(P, dtype=torch.float64)
    done = torch.zeros(P, dtype=torch.bool)
    color = torch.zeros(P, 3, dtype=torch.float64)
    dsum = torch.zeros(P, dtype=torch.float64)
    order = sorted(range(means2d.shape[0]), key=lambda i: (float(depths[i].detach()), i))
    for i in order:
        r = int(radii[i])
        if r <= 0:
            continue
        dx, dy = u - means2d[i, 0], v - means2d[i, 1]
        a, b, c = conics[i]
        power = -0.5 * (a * dx * dx + 2.0 * b * dx * dy + c * dy * dy)
        alpha = torch.clamp(opacities[i] * torch.exp(power), max=0.99)
        use = (dx.abs() <= r) & (dy.abs() <= r) & (power <= 0) & (alpha >= 1.0 / 255.0) & ~done
        next_T = T * (1.0 - alpha)
        stop = use & (next_T < 1e-4)
        done = done | stop
        use = use & ~stop
        w = torch.where(use, alpha * T, torch.zeros_like(T))
        color = color + w[:, None] * colors[i]
        dsum = dsum + w * depths[i]
        T = torch.where(use, next_T, T)
    color = color + T[:, None] * background
    return color.T.reshape(3, height, width), dsum.reshape(height, width), (1.0 - T).reshape(height, width)


def radius_from(cov2d, opacities):
    """Spec radius: ceil(sqrt(2 ln(255 o) lambda_max)), 0 when 255 o <= 1."""
    lam = torch.linalg.eigvalsh(cov2d.to(torch.float64))[:, -1]
    o = opacities.to(torch.float64)
    ok = 255.0 * o > 1.0
    r = torch.ceil(torch.sqrt(2.0 * torch.log(torch.where(ok, 255.0 * o, torch.ones_like(o))) * lam))
    return torch.where(ok, r, torch.zeros_like(r)).to(torch.int32)


def make_scene(n, width, height, seed, sigma=(0.5, 6.0), opacity=(0.05, 0.99), margin=0.2, dtype=torch.float32):
    """Random 2D scene with spec-consistent radii. ``margin``: fraction of the image the means may lie outside."""
    g = torch.Generator().manual_seed(seed)
    rnd = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    lo_x, lo_y = -margin * width, -margin * height
    means = torch.stack([lo_x + rnd(n) * width * (1 + 2 * margin), lo_y + rnd(n) * height * (1 + 2 * margin)], 1)
    s = torch.exp(math.log(sigma[0]) + rnd(n, 2) * (math.log(sigma[1]) - math.log(sigma[0])))
    th = rnd(n) * math.pi
    R = torch.stack([torch.cos(th), -torch.sin(th), torch.sin(th), torch.cos(th)], 1).reshape(n, 2, 2)
    cov = R @ torch.diag_embed(s * s) @ R.transpose(1, 2) + 0.3 * torch.eye(2, dtype=torch.float64)
    inv = torch.linalg.inv(cov)
    conics = torch.stack([inv[:, 0, 0], inv[:, 0, 1], inv[:, 1, 1]], 1)
    op = opacity[0] + rnd(n) * (opacity[1] - opacity[0])
    colors = rnd(n, 3)
    depths = 0.5 + 4.0 * rnd(n)
    radii = radius_from(cov, op)
    bg = rnd(3)
    cast = lambda t: t.to(dtype)  # noqa: E731
    return dict(means2d=cast(means), conics=cast(conics), colors=cast(colors), opacities=cast(op),
                depths=cast(depths), radii=radii, width=width, height=height, background=cast(bg))


DIFF_KEYS = ("means2d", "conics", "colors", "opacities", "depths", "background")


def _loss_weights(width, height, seed):
    g = torch.Generator().manual_seed(seed + 1000)
    return (torch.randn(3, height, width, generator=g, dtype=torch.float64),
            torch.randn(height, width, generator=g, dtype=torch.float64),
            torch.randn(height, width, generator=g, dtype=torch.float64))


def _run(fn, scene, weights, dtype):
    inputs = {k: (v.detach().to(dtype).requires_grad_(True) if k in DIFF_KEYS else v) for k, v in scene.items()}
    out = fn(**inputs)
    loss = sum((o.to(torch.float64) * w).sum() for o, w in zip(out, weights))
    loss.backward()
    return [o.detach().to(torch.float64) for o in out], {k: inputs[k].grad.to(torch.float64) for k in DIFF_KEYS}


def _assert_grads_close(got, ref, rtol=1e-3, label=""):
    for k in DIFF_KEYS:
        g, r = got[k], ref[k]
        scale = r.abs().max().item()
        err = (g - r).abs().max().item()
        assert err <= rtol * max(scale, 1e-6), f"{label} grad {k}: max err {err:.3g} vs max |ref| {scale:.3g}"


SCENES = {
    # name: (n, width, height, kwargs)
    "single_1x1": (1, 1, 1, dict(sigma=(0.5, 2.0), margin=0.0)),
    "few_17x13": (7, 17, 13, dict()),
    "many_17x13": (120, 17, 13, dict(sigma=(0.5, 3.0))),
    "mid_64x48": (200, 64, 48, dict()),
    "dense_terminating_64x48": (500, 64, 48, dict(sigma=(2.0, 10.0), opacity=(0.6, 0.99))),
    "huge_64x48": (6, 64, 48, dict(sigma=(20.0, 60.0), opacity=(0.3, 0.99))),
    "tiny_64x48": (300, 64, 48, dict(sigma=(0.05, 0.6))),
    "near_clamp_33x21": (40, 33, 21, dict(sigma=(1.0, 4.0), opacity=(0.985, 1.0))),
    "faint_near_cutoff_33x21": (150, 33, 21, dict(opacity=(1.0 / 255.0, 0.02))),
    "offscreen_40x30": (150, 40, 30, dict(sigma=(1.0, 12.0), margin=1.0)),
}


def _assert_outputs_close(out, ref, atol=1e-4, label=""):
    for name, o, r in zip(("color", "depth_sum", "alpha"), out, ref):
        err = (o - r).abs().max().item()
        assert err <= atol, f"{label} {name}: max err {err:.3g}"


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", list(SCENES))
def test_matches_oracle(backend, name):
    n, w, h, kw = SCENES[name]
    seed = sum(map(ord, name))
    scene = make_scene(n, w, h, seed, **kw)
    weights = _loss_weights(w, h, seed)
    ref_out, ref_grad = _run(oracle, scene, weights, torch.float64)
    out, grad = _run(lambda **s: rasterize(**s, backend=backend), scene, weights, torch.float32)
    _assert_outputs_close(out, ref_out, label=f"{backend}/{name}")
    _assert_grads_close(grad, ref_grad, label=f"{backend}/{name}")


def test_dense_scene_really_terminates_early():
    """Guard that the 'dense' scene exercises early termination (else its test proves nothing about it)."""
    n, w, h, kw = SCENES["dense_terminating_64x48"]
    s = make_scene(n, w, h, sum(map(ord, "dense_terminating_64x48")), **kw)
    # Without termination, T would reach far below 1e-4 in some pixels: check the product of (1-alpha) bound.
    _, _, acc = oracle(**s)
    assert (acc > 1 - 1.5e-4).float().mean() > 0.2, "scene too sparse to trigger early termination"


def test_torch_float64_matches_oracle_tightly():
    scene = make_scene(80, 23, 19, 7, sigma=(0.5, 5.0), dtype=torch.float64)
    weights = _loss_weights(23, 19, 7)
    ref_out, ref_grad = _run(oracle, scene, weights, torch.float64)
    out, grad = _run(lambda **s: rasterize(**s, backend="torch", chunk_elems=2000), scene, weights, torch.float64)
    _assert_outputs_close(out, ref_out, atol=1e-10, label="torch64")
    _assert_grads_close(grad, ref_grad, rtol=1e-8, label="torch64")


def test_gradcheck_torch_float64():
    scene = make_scene(5, 7, 6, 3, sigma=(0.8, 2.5), opacity=(0.3, 0.9), margin=0.0, dtype=torch.float64)
    keys = DIFF_KEYS

    def f(*args):
        kw = dict(scene)
        kw.update(dict(zip(keys, args)))
        return rasterize(**kw, backend="torch")

    args = tuple(scene[k].clone().requires_grad_(True) for k in keys)
    assert torch.autograd.gradcheck(f, args, eps=1e-6, atol=1e-6, rtol=1e-4)


@pytest.mark.parametrize("backend", BACKENDS)
def test_radii_zero_ignored(backend):
    scene = make_scene(60, 32, 24, 11)
    kill = torch.arange(60) % 3 == 0
    culled = dict(scene, radii=torch.where(kill, torch.zeros_like(scene["radii"]), scene["radii"]))
    kept = {k: (v[~kill] if isinstance(v, torch.Tensor) and v.shape[:1] == (60,) else v) for k, v in scene.items()}
    a = rasterize(**culled, backend=backend)
    b = rasterize(**kept, backend=backend)
    for x, y in zip(a, b):
        assert torch.equal(x, y)


@pytest.mark.parametrize("backend", BACKENDS)
def test_empty_pixels_are_exact_background(backend):
    """Pixels no Gaussian touches must be written with the background and alpha 0 exactly (no stale buffers)."""
    scene = make_scene(10, 64, 48, 5, sigma=(0.5, 1.5), margin=0.0)
    color, dsum, acc = rasterize(**scene, backend=backend)
    ref_color, _, ref_acc = oracle(**scene)
    empty = ref_acc == 0
    assert empty.float().mean() > 0.5
    assert torch.equal(acc[empty], torch.zeros_like(acc[empty]))
    assert torch.equal(dsum[empty], torch.zeros_like(dsum[empty]))
    bg = scene["background"]
    assert torch.equal(color[:, empty], bg[:, None].expand(3, int(empty.sum())))
    for o in (color, dsum, acc):
        assert torch.isfinite(o).all()


def test_no_gaussians_at_all():
    for backend in ("torch", "cpu"):
        scene = make_scene(0, 9, 5, 1)
        color, dsum, acc = rasterize(**scene, backend=backend)
        assert torch.equal(color, scene["background"][:, None, None].expand(3, 5, 9))
        assert torch.equal(acc, torch.zeros(5, 9)) and torch.equal(dsum, torch.zeros(5, 9))


@pytest.mark.parametrize("backend", BACKENDS)
def test_deterministic(backend):
    scene = make_scene(400, 64, 48, 21, sigma=(1.0, 8.0))
    weights = _loss_weights(64, 48, 21)
    o1, g1 = _run(lambda **s: rasterize(**s, backend=backend), scene, weights, torch.float32)
    o2, g2 = _run(lambda **s: rasterize(**s, backend=backend), scene, weights, torch.float32)
    for a, b in zip(o1, o2):
        assert torch.equal(a, b)
    for k in DIFF_KEYS:
        assert torch.equal(g1[k], g2[k]), k


def test_depth_ties_broken_by_index():
    scene = make_scene(30, 20, 20, 9, sigma=(2.0, 6.0), opacity=(0.5, 0.9), margin=0.0)
    scene["depths"] = torch.ones(30)  # all tied: order must be the index order
    for backend in ("torch", "cpu"):
        out = rasterize(**scene, backend=backend)
        ref = oracle(**scene)
        _assert_outputs_close([o.double() for o in out], ref, label=f"ties/{backend}")


def test_bad_shapes_raise():
    scene = make_scene(4, 8, 8, 0)
    with pytest.raises(ValueError, match="conics"):
        rasterize(**dict(scene, conics=scene["conics"][:, :2]))
    with pytest.raises(ValueError, match="backend"):
        rasterize(**scene, backend="vulkan")


@pytest.mark.skipif(not cpu_kernel.cpu_kernel_available(), reason="CPU rasterizer kernel could not be built")
def test_cpu_poisoned_buffers_are_fully_overwritten():
    """NaN-prefilled outputs and gradient records (debug flag) must give the same, finite, results."""
    scene = make_scene(150, 50, 37, 13, sigma=(0.5, 6.0))  # edge tiles partly outside the image, empty pixels
    weights = _loss_weights(50, 37, 13)
    clean_out, clean_grad = _run(lambda **s: cpu_kernel.rasterize_cpu(**s, poison=False), scene, weights,
                                 torch.float32)
    out, grad = _run(lambda **s: cpu_kernel.rasterize_cpu(**s, poison=True), scene, weights, torch.float32)
    for a, b in zip(out, clean_out):
        assert torch.isfinite(a).all() and torch.equal(a, b)
    for k in DIFF_KEYS:
        assert torch.isfinite(grad[k]).all() and torch.equal(grad[k], clean_grad[k]), k


@pytest.mark.skipif(not cpu_kernel.cpu_kernel_available(), reason="CPU rasterizer kernel could not be built")
def test_cpu_agrees_with_torch_on_larger_scene():
    scene = make_scene(3000, 160, 120, 99, sigma=(0.5, 8.0), margin=0.1)
    weights = _loss_weights(160, 120, 99)
    t_out, t_grad = _run(lambda **s: rasterize(**s, backend="torch"), scene, weights, torch.float32)
    c_out, c_grad = _run(lambda **s: rasterize(**s, backend="cpu"), scene, weights, torch.float32)
    _assert_outputs_close(c_out, t_out, label="cpu-vs-torch")
    _assert_grads_close(c_grad, t_grad, label="cpu-vs-torch")


def test_cpu_rejects_non_cpu_tensors_clearly():
    scene = make_scene(3, 8, 8, 0)
    scene["means2d"] = scene["means2d"].to("meta")
    with pytest.raises(ValueError, match="means2d"):
        cpu_kernel.rasterize_cpu(**scene)


def test_cpu_backend_without_compiler_falls_back_with_one_warning(tmp_path):
    """No install-time build and no usable compiler: backend='cpu' must warn once and give the torch result (checked
    in a fresh process)."""
    import os
    import subprocess
    import sys

    code = (
        "import warnings, torch\n"
        "warnings.simplefilter('always')\n"
        "from dgslam.render.rasterize import rasterize\n"
        "s = dict(means2d=torch.tensor([[3.0, 2.0]]), conics=torch.tensor([[0.5, 0.0, 0.5]]),\n"
        "         colors=torch.ones(1, 3), opacities=torch.tensor([0.8]), depths=torch.ones(1),\n"
        "         radii=torch.tensor([4], dtype=torch.int32), width=7, height=5, background=torch.zeros(3))\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    a = rasterize(**s, backend='cpu'); b = rasterize(**s, backend='cpu')\n"
        "n = sum('could not be built' in str(x.message) for x in w)\n"
        "ref = rasterize(**s, backend='torch')\n"
        "assert n == 1, n\n"
        "assert all(torch.equal(x, y) for x, y in zip(a, ref))\n"
        "print('OK')\n"
    )
    # DGSLAM_KERNEL=jit: skip the install-time build, so the just-in-time build is the one that fails
    env = dict(os.environ, CXX=str(tmp_path / "no-such-compiler"), DGSLAM_EXT_DIR=str(tmp_path / "ext"), DGSLAM_KERNEL="jit")
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and "OK" in res.stdout, res.stdout + res.stderr
