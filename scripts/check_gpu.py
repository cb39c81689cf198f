#!/usr/bin/env python
"""The GPU path in one run: parity checks, SLAM at full resolution, a short training run; one JSON file of results.

Steps (each one's result is written to OUT_DIR/gpu_check.json as soon as it is known, so a run stopped by its
time limit keeps what it measured):

1. ``render_parity``: gsplat (CUDA) against this project's CPU kernel (on the CPU) on seeded random scenes: colour,
   expected depth, opacity and the gradients (dgslam/render/check.py);
2. ``droid_parity``: the DROID network (random weights) on CUDA against the CPU on the same input: features and
   one update's flow target and confidence (TF32 off);
3. ``slam``: dgslam run on synthetic walking_xyz and crowd (150 frames) and on fr1/rpy 400_599 (where ../shared
   has it) at the native 640 x 480 with a full-resolution map (``data.resize=null``, downscales 1): rows
   ``{sequence, ate_rmse_m, psnr, fps, peak_gpu_mb, timing_s}``;
4. ``train``: ``train_update.py configs/train/gpu.yaml`` for ``--train-seconds``: steps/s, the last validation
   EPE beside the zero-motion EPE.

``--dry-run``: the same steps on the CPU at tiny sizes (gsplat's own torch stages stand in for its CUDA build,
dgslam/render/gsplat_reference.py; an 8-frame 160 x 120 clip; the tiny training config) - what the test suite runs.

Exit code: 1 when a parity check fails, 2 when no GPU is visible without --dry-run, else 0 (a failed SLAM or
training step is recorded in the JSON with its error and does not change the exit code).

Usage:
  bash scripts/check_gpu.sh output/gpu_check            # on a machine with an NVIDIA GPU
  bash scripts/check_gpu.sh output/gpu_check --dry-run  # anywhere
"""
from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dgslam  # noqa: E402,F401  (first: it sets OMP_WAIT_POLICY before torch's OpenMP loads)
import torch  # noqa: E402

from dgslam.utils.io import write_json_atomic  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
TOL = {"image": 2e-2, "depth": 2e-2, "grad": 5e-2, "droid": 1e-3}


def render_parity(device: torch.device, dry: bool) -> dict:
    from dgslam.render.check import SCENE_SIZES, compare_backends, format_report
    from dgslam.render.gsplat_backend import gsplat_available

    if not gsplat_available():
        return {"ok": False, "error": "import gsplat failed (pip install gsplat==1.5.3)"}
    test = "gsplat_ref" if dry else "gsplat"
    sizes = [(200, 48, 40)] if dry else SCENE_SIZES[:4]
    rows = compare_backends(test, "cpu", device, n_scenes=len(sizes), sizes=sizes, ref_device=torch.device("cpu"))
    ok, text = format_report(rows, test, "cpu", TOL["image"], TOL["depth"], TOL["grad"])
    print(text, flush=True)
    return {"ok": bool(ok), "test": test, "reference": "cpu", "tolerances": TOL, "rows": rows}


def droid_parity(device: torch.device, dry: bool) -> dict:
    import torch.nn.functional as F

    from dgslam.frontend.config import FrontendConfig
    from dgslam.frontend.operators.droid import DroidUpdate, coords_grid
    from dgslam.frontend.network import DroidNet

    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    H, W = (48, 64) if dry else (240, 320)
    g = torch.Generator().manual_seed(0)
    base = F.avg_pool2d(torch.rand(1, 3, H + 8, W + 8, generator=g), 3, 1, 1)[0]
    imgs = [base[:, 4:4 + H, 4:4 + W].contiguous(), base[:, 4:4 + H, 6:6 + W].contiguous(),
            base[:, 3:3 + H, 4:4 + W].contiguous()]
    torch.manual_seed(0)
    net = DroidNet().eval()
    out = {}
    for name, dev in (("ref", torch.device("cpu")), ("test", device)):
        n = net.to(dev)
        op = DroidUpdate(FrontendConfig(), dev, n)
        for i, im in enumerate(imgs):
            op.add_frame(i, im.to(dev), None)
        ii, jj = torch.tensor([0, 1, 0, 2], device=dev), torch.tensor([1, 0, 2, 0], device=dev)
        h, w = H // 8, W // 8
        coords = coords_grid(h, w).to(dev)[None].expand(4, h, w, 2).clone()
        with torch.no_grad():
            fmap = n.extract_features(torch.stack(imgs).to(dev))[0]
            rev = op.update(ii, jj, coords, torch.ones(4, h, w, dtype=torch.bool, device=dev))
        out[name] = {"fmap": fmap.cpu(), "target": rev.target.cpu(), "weight": rev.weight.cpu()}
    rel = {k: float((out["test"][k] - out["ref"][k]).norm() / out["ref"][k].norm().clamp_min(1e-12))
           for k in out["ref"]}
    ok = all(v <= TOL["droid"] for v in rel.values())
    print(f"DROID network {device} vs cpu: relative differences {rel} -> {'PASS' if ok else 'FAIL'}", flush=True)
    return {"ok": ok, "relative": rel, "tolerance": TOL["droid"], "size": [W, H]}


def slam_jobs(dry: bool) -> list[tuple[str, str, list[str]]]:
    full = ["data.resize=null", "mapping.downscale=1", "tracking.downscale=1"]
    if dry:
        tiny = ["data.synthetic_frames=8", "data.synthetic_overrides=[sensor.width=160, sensor.height=120]",
                "mapping.iters=4", "mapping.first_iters=10", "mapping.min_iters=2", "frontend.filter_thresh=4.0",
                "output.mesh=false"]
        return [("synthetic/walking_xyz", "configs/synthetic_slam/walking_xyz.yaml", full + tiny)]
    jobs = [(f"synthetic/{p}", f"configs/synthetic_slam/{p}.yaml", full + ["data.synthetic_frames=150"])
            for p in ("walking_xyz", "crowd")]
    seq = SHARED / "tum_fr1_rpy_400_599"
    if seq.is_dir():
        jobs.append(("tum/fr1_rpy_400_599", "configs/tum/tum.yaml",
                     full + [f"data.root={seq.parent}", f"data.sequence={seq.name}", "data.camera=fr1",
                             "masks.semantic.provider=none"]))
    return jobs


def run_slam(out: Path, device: torch.device, dry: bool, timeout: float) -> list[dict]:
    rows = []
    for name, config, ov in slam_jobs(dry):
        run_dir = out / "slam" / name.replace("/", "_")
        shutil.rmtree(run_dir, ignore_errors=True)
        cmd = [sys.executable, str(ROOT / "scripts" / "run_slam.py"), config, *ov, f"device={device.type}",
               "--out", str(run_dir), "--no-progress"]
        t0 = time.perf_counter()
        try:
            p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
            err = None if p.returncode == 0 else p.stderr.strip()[-800:]
        except subprocess.TimeoutExpired:
            err = f"ran past {timeout:.0f} s"
        row = {"sequence": name, "ate_rmse_m": None, "psnr": None, "fps": None, "peak_gpu_mb": None,
               "wall_s": time.perf_counter() - t0, "error": err}
        try:
            m = json.loads((run_dir / "metrics.json").read_text())
            row.update(ate_rmse_m=m.get("ate_rmse_m"), psnr=m.get("psnr"), fps=m.get("fps"),
                       peak_gpu_mb=m.get("peak_gpu_mb"), peak_mb=m.get("peak_mb"), timing_s=m.get("timing_s"),
                       resolution=m.get("resolution"), map_resolution=m.get("map_resolution"),
                       keyframes=m.get("keyframes"), status=m.get("status"))
        except (OSError, ValueError):
            pass
        print(f"SLAM {name}: ATE {row['ate_rmse_m']} m, PSNR {row['psnr']}, {row['fps']} frames/s, peak GPU "
              f"{row['peak_gpu_mb']} MiB" + (f"  error: {err}" if err else ""), flush=True)
        rows.append(row)
    return rows


def _csv_rows(path: Path) -> list[dict]:
    try:
        with open(path, newline="") as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def run_train(out: Path, device: torch.device, dry: bool, seconds: float) -> dict:
    run_dir = out / "train"
    shutil.rmtree(run_dir, ignore_errors=True)
    config = "configs/train/tiny.yaml" if dry else "configs/train/gpu.yaml"
    ov = ["val_every=20"] if dry else ["val_every=200", "val_clips=4", "optim.steps=100000"]
    cmd = [sys.executable, str(ROOT / "scripts" / "train_update.py"), config, *ov, f"device={device.type}",
           "--out", str(run_dir), "--no-progress"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        _, err = proc.communicate(timeout=seconds)
        stopped = False
    except subprocess.TimeoutExpired:  # the fixed time is up: what it logged so far is the measurement
        proc.kill()
        _, err = proc.communicate()
        stopped = True
    train, val = _csv_rows(run_dir / "train_log.csv"), _csv_rows(run_dir / "val_log.csv")
    res = {"config": config, "seconds": time.perf_counter() - t0, "stopped_at_time_limit": stopped,
           "steps": int(train[-1]["step"]) if train else 0, "steps_per_s": None, "val_epe": None,
           "val_epe_zero": None, "error": None if stopped or proc.returncode == 0 else (err or "").strip()[-800:]}
    s_per_step = [float(r["s_per_step"]) for r in train[1:] if r.get("s_per_step")]
    if s_per_step:
        res["steps_per_s"] = len(s_per_step) / sum(s_per_step)
    if val:
        res["val_epe"], res["val_epe_zero"] = float(val[-1]["epe"]), float(val[-1]["epe_zero"])
        res["val_step"] = int(val[-1]["step"])
    print(f"train {config}: {res['steps']} steps, {res['steps_per_s']} steps/s, val EPE {res['val_epe']} "
          f"(zero motion {res['val_epe_zero']})", flush=True)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path, help="output folder (gpu_check.json, the runs)")
    ap.add_argument("--dry-run", action="store_true", help="the same steps on the CPU at tiny sizes")
    ap.add_argument("--train-seconds", type=float, default=300.0, help="training time (default 300; dry run: 120)")
    ap.add_argument("--slam-timeout", type=float, default=240.0, help="seconds per SLAM run before it is stopped")
    ap.add_argument("--skip", default="", help="comma-separated steps to leave out (render,droid,slam,train)")
    args = ap.parse_args(argv)
    dry = args.dry_run
    if not dry and not torch.cuda.is_available():
        print("error: no CUDA device visible to torch; run on a machine with an NVIDIA GPU, or pass --dry-run",
              file=sys.stderr)
        return 2
    device = torch.device("cpu" if dry else "cuda")
    skip = {s.strip() for s in args.skip.split(",") if s.strip()}
    args.out.mkdir(parents=True, exist_ok=True)
    res = {"dry_run": dry, "device": torch.cuda.get_device_name(0) if not dry else "cpu",
           "torch": torch.__version__, "render_parity": None, "droid_parity": None, "slam": [], "train": None}
    path = args.out / "gpu_check.json"
    write_json_atomic(path, res)
    steps = [("render_parity", "render", lambda: render_parity(device, dry)),
             ("droid_parity", "droid", lambda: droid_parity(device, dry)),
             ("slam", "slam", lambda: run_slam(args.out, device, dry, args.slam_timeout)),
             ("train", "train", lambda: run_train(args.out, device, dry, min(args.train_seconds, 120.0) if dry
                                                  else args.train_seconds))]
    for key, short, fn in steps:
        if short in skip:
            continue
        try:
            res[key] = fn()
        except Exception as e:  # noqa: BLE001 - one step's failure is recorded, the others still run
            res[key] = {"ok": False, "error": f"{type(e).__name__}: {e}"}
            print(f"{key}: {type(e).__name__}: {e}", file=sys.stderr, flush=True)
        write_json_atomic(path, res)
    failed = [k for k in ("render_parity", "droid_parity") if isinstance(res[k], dict) and not res[k].get("ok")]
    print(f"wrote {path}" + (f"; parity FAILED: {', '.join(failed)}" if failed else "; parity checks passed"))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
