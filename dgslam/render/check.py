"""Backend-vs-backend agreement check behind ``scripts/check_gsplat.py`` (outputs and gradients on random scenes)."""
from __future__ import annotations

import math

import torch

from dgslam.geometry import se3
from dgslam.geometry.camera import Intrinsics
from dgslam.render.gsplat_backend import from_gsplat, gsplat_inputs
from dgslam.render.gsplat_reference import rasterization_reference
from dgslam.render.render import render_tensors

Tensor = torch.Tensor

SCENE_SIZES = [(500, 64, 48), (2000, 160, 120), (5000, 321, 239), (20000, 320, 240), (3000, 640, 480)]  # (N, W, H)
GRAD_NAMES = ("means", "scales", "quats", "opacities", "sh", "pose")


def check_scene(n: int, width: int, height: int, seed: int, device: torch.device) -> tuple[dict, Intrinsics, Tensor, Tensor]:
    """Seeded scene in front of a random camera: Gaussians 1.5-4.5 m away covering the image, scales 1-8 cm."""
    g = torch.Generator().manual_seed(seed)
    f = 0.9 * width
    cam = Intrinsics(fx=f, fy=f, cx=(width - 1) / 2, cy=(height - 1) / 2, width=width, height=height)
    z = 1.5 + 3 * torch.rand(n, generator=g)
    x = (torch.rand(n, generator=g) * 2 - 1) * 0.6 * width / f * z
    y = (torch.rand(n, generator=g) * 2 - 1) * 0.6 * height / f * z
    pc = torch.stack([x, y, z], -1)
    xi = torch.cat([torch.randn(3, generator=g) * 0.3, torch.randn(3, generator=g) * 0.2])
    T_wc = se3.se3_exp(xi)
    scene = dict(
        means=se3.transform_points(T_wc, pc),
        quats=torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
        scales=torch.exp(math.log(0.01) + math.log(8.0) * torch.rand(n, 3, generator=g)),
        opacities=0.05 + 0.9 * torch.rand(n, generator=g),
        sh=torch.randn(n, 16, 3, generator=g) * 0.3,
    )
    scene = {k: v.to(device) for k, v in scene.items()}
    return scene, cam, se3.inverse(T_wc).to(device), torch.rand(3, generator=g).to(device)


def _render_with_grads(scene, cam, T_cw, bg, backend, loss_w):
    """``backend``: a render backend, or ``gsplat_ref`` (gsplat's own torch stages, dgslam/render/gsplat_reference.py,
    fed what the gsplat backend passes)."""
    s = {k: v.clone().requires_grad_(True) for k, v in scene.items()}
    xi = torch.zeros(6, device=T_cw.device, dtype=T_cw.dtype, requires_grad=True)
    T = se3.se3_exp(xi) @ T_cw
    if backend == "gsplat_ref":
        args = gsplat_inputs(s["means"], s["quats"], s["scales"], s["opacities"], s["sh"], cam, T, 0.01, 3)
        out = from_gsplat(*rasterization_reference(**args), bg, scene["means"].shape[0])
    else:
        out = render_tensors(**s, camera=cam, world_to_camera=T, background=bg, backend=backend)
    wc, wd, wa = loss_w
    loss = (out.color * wc).sum() + (out.depth * wd).sum() + (out.alpha * wa).sum()
    loss.backward()
    grads = {k: s[k].grad for k in s}
    grads["pose"] = xi.grad
    return out, grads


def compare_backends(test: str, ref: str, device: torch.device, n_scenes: int = len(SCENE_SIZES), seed: int = 0,
                     ref_device: torch.device | None = None, sizes: list | None = None) -> list[dict]:
    """One row per scene: max abs image differences and relative gradient differences of ``test`` (on ``device``)
    vs ``ref`` (on ``ref_device``, default the same); ``sizes``: ``(N, W, H)`` per scene (default SCENE_SIZES)."""
    rows = []
    ref_device = device if ref_device is None else torch.device(ref_device)
    for i, (n, w, h) in enumerate((SCENE_SIZES if sizes is None else sizes)[:n_scenes]):
        scene, cam, T_cw, bg = check_scene(n, w, h, seed + i, torch.device("cpu"))
        g = torch.Generator().manual_seed(seed + 1000 + i)
        loss_w = tuple(torch.rand(s, generator=g) for s in ((3, h, w), (h, w), (h, w)))
        on = lambda d: ({k: v.to(d) for k, v in scene.items()}, cam, T_cw.to(d), bg.to(d),  # noqa: E731
                        tuple(x.to(d) for x in loss_w))
        sa, ca, Ta, ba, wa = on(device)
        a, ga = _render_with_grads(sa, ca, Ta, ba, test, wa)
        sb, cb, Tb, bb, wb = on(ref_device)
        b, gb = _render_with_grads(sb, cb, Tb, bb, ref, wb)
        a = type(a)(**{k: (v.detach().cpu() if torch.is_tensor(v) else v) for k, v in vars(a).items()})
        b = type(b)(**{k: (v.detach().cpu() if torch.is_tensor(v) else v) for k, v in vars(b).items()})
        ga, gb = ({k: v.cpu() for k, v in gr.items()} for gr in (ga, gb))
        solid = (b.alpha > 0.5) & (a.alpha > 0.5)
        row = dict(
            n=n, width=w, height=h,
            color=float((a.color - b.color).abs().max()),
            alpha=float((a.alpha - b.alpha).abs().max()),
            depth=float((a.depth - b.depth)[solid].abs().max()) if solid.any() else 0.0,
        )
        for k in GRAD_NAMES:
            row["grad_" + k] = float((ga[k] - gb[k]).norm() / gb[k].norm().clamp_min(1e-12))
        rows.append(row)
    return rows


def format_report(rows: list[dict], test: str, ref: str, tol_image: float, tol_depth: float, tol_grad: float) -> tuple[bool, str]:
    """A fixed-width table of ``rows`` with PASS/FAIL per row; returns (all passed, text)."""
    head = ["N", "WxH", "color", "alpha", "depth"] + ["d_" + k[:7] for k in GRAD_NAMES] + ["result"]
    lines = [f"{test} vs {ref}: max |diff| of images, relative |diff| of gradients", "  ".join(f"{h:>9}" for h in head)]
    ok_all = True
    for r in rows:
        ok = r["color"] <= tol_image and r["alpha"] <= tol_image and r["depth"] <= tol_depth
        ok = ok and all(r["grad_" + k] <= tol_grad for k in GRAD_NAMES)
        ok_all &= ok
        vals = [f"{r['n']:>9d}", f"{str(r['width']) + 'x' + str(r['height']):>9}"]
        vals += [f"{r[k]:9.2e}" for k in ("color", "alpha", "depth")] + [f"{r['grad_' + k]:9.2e}" for k in GRAD_NAMES]
        vals.append(f"{'PASS' if ok else 'FAIL':>9}")
        lines.append("  ".join(vals))
    lines.append(f"tolerances: image {tol_image:g}, depth {tol_depth:g} m, gradients {tol_grad:g} relative")
    return ok_all, "\n".join(lines)
