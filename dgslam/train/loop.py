"""The training loop of the update operator: clips -> unrolled update + BA -> losses -> AdamW, with checkpoints,
resume, validation on held-out seeds and a CSV log.

Output folder::

    config.yaml        the resolved config
    train_log.csv      step, lr, loss and its terms, EPE, pose errors, confidence on static / dynamic cells, s/step
    val_log.csv        the same over the validation clips (held-out seeds), plus the clips' ATE (cm)
    step_NNNNNN.pth    checkpoints (the last ``keep_checkpoints``) and last.pth: model (a state dict of
                       :class:`dgslam.frontend.network.droid_net.DroidNet`), net_size, optimizer, scheduler, step,
                       config, command; every one loads with ``frontend.weights=PATH``
    model.pth          the final model alone (state dict, net_size, config, command, validation): what to ship
"""
from __future__ import annotations

import csv
import logging
import math
import os
import time
from pathlib import Path
from typing import Optional

import numpy as np
import torch
from tqdm import tqdm

from dgslam.config import to_dict, write_yaml_atomic
from dgslam.eval.align import umeyama
from dgslam.frontend.network.checkpoint import load_droid_checkpoint
from dgslam.frontend.network.droid_net import DroidNet, NetSize
from dgslam.train.config import TrainConfig
from dgslam.train.data import ClipDataset, StepSampler, first_item, load_sequences
from dgslam.train.losses import clip_targets, training_loss
from dgslam.train.unroll import unroll
from dgslam.utils.cli import resolve_device
from dgslam.utils.io import atomic_path

log = logging.getLogger("dgslam.train")

TRAIN_COLUMNS = ["step", "lr", "loss", "flow", "residual", "pose", "weight", "confidence", "epe", "trans_err_m", "rot_err_deg",
                 "weight_static", "weight_dynamic", "valid_fraction", "s_per_step", "epe_zero", "match", "match_acc"]
VAL_COLUMNS = ["step", "loss", "epe", "trans_err_m", "rot_err_deg", "weight_static", "weight_dynamic", "ate_cm",
               "epe_zero", "match", "match_acc"]


RESUME_FREE_KEYS = ("workers", "threads", "tensorboard", "device")  # may change between a run and its resume


class TrainError(ValueError):
    """A training run that cannot start or resume (the message names the folder or the keys)."""


def net_size(cfg: TrainConfig) -> NetSize:
    m = cfg.model
    return NetSize(base_dim=m.base_dim, feature_dim=m.feature_dim, context_dim=m.context_dim, corr_dim=m.corr_dim,
                   flow_dim=m.flow_dim, corr_levels=m.corr_levels, corr_radius=m.corr_radius)


def make_scheduler(opt, cfg: TrainConfig):
    o = cfg.optim
    if o.schedule == "onecycle":
        return torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=o.lr, total_steps=max(o.steps, 2),
                                                   pct_start=o.warmup, anneal_strategy="linear",
                                                   cycle_momentum=False)
    if o.schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(o.steps, 1))
    return torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)


def _save(path: Path, obj: dict) -> None:
    with atomic_path(path) as tmp:
        torch.save(obj, tmp)


def clip_ate_cm(un, clip: dict) -> float:
    """ATE (cm, SE(3)-aligned) of the clip's poses after the last update against the ground truth."""
    est = torch.linalg.inv(un.poses[-1].detach()).cpu().numpy()[:, :3, 3]
    gt = clip["poses"].numpy()[:, :3, 3]
    R, t, _ = umeyama(est, gt, with_scale=False)
    return float(np.sqrt(np.mean(np.sum((est @ R.T + t - gt) ** 2, axis=1))) * 100)


class _Csv:
    def __init__(self, path: Path, columns: list[str], resume: bool):
        self.path, self.columns = path, columns
        if resume and path.is_file():  # a run started by an older version keeps its own columns
            with open(path, newline="") as f:
                header = next(csv.reader(f), None)
            if header:
                self.columns = header
        else:
            with open(path, "w", newline="") as f:
                csv.writer(f).writerow(columns)

    def write(self, row: dict) -> None:
        with open(self.path, "a", newline="") as f:
            csv.writer(f).writerow([row.get(c, "") for c in self.columns])


def validate(net, ds: ClipDataset, cfg: TrainConfig, device: torch.device) -> dict:
    """Mean metrics of ``ds``'s clips (no gradients)."""
    net.eval()
    rows = []
    with torch.no_grad():
        for k in range(len(ds)):
            clip = ds[k]
            un = unroll(net, clip, cfg.unroll, device)
            _, parts = training_loss(un, clip_targets(clip, un, cfg.loss.occlusion_tol), cfg.loss)
            parts["ate_cm"] = clip_ate_cm(un, clip)
            rows.append(parts)
    net.train()
    out = {}
    for c in VAL_COLUMNS[1:]:
        vals = [r[c] for r in rows if not (isinstance(r[c], float) and math.isnan(r[c]))]
        out[c] = float(np.mean(vals)) if vals else float("nan")
    return out


def train(cfg: TrainConfig, out_dir: str | os.PathLike, resume: bool = False, progress: bool = True,
          command: str = "", stop_after: Optional[int] = None) -> dict:
    """Train as ``cfg`` says into ``out_dir``; returns the last validation metrics.

    ``stop_after``: stop (with a checkpoint) after this step, as a killed run would have (``--resume`` continues).
    """
    out = Path(out_dir)
    device = resolve_device(cfg.device)
    torch.set_num_threads(max(1, cfg.threads))
    state = None
    if resume:
        p = out / "last.pth"
        if not p.is_file():
            raise TrainError(f"--resume: no checkpoint in {out} (last.pth)")
        state = torch.load(p, map_location="cpu", weights_only=False)
        diff = _differences(state["config"], to_dict(cfg), to_dict(TrainConfig()))
        if diff:
            raise TrainError(f"--resume: {p} was trained with another config; keys that differ: {diff}")
    elif (out / "last.pth").is_file():
        raise TrainError(f"{out} already holds a training run (last.pth): --resume it or choose another --out")
    out.mkdir(parents=True, exist_ok=True)
    write_yaml_atomic(cfg, out / "config.yaml")
    torch.manual_seed(cfg.seed)
    size = net_size(cfg)
    net = DroidNet(size)
    if cfg.model.init_from and state is None:
        src = load_droid_checkpoint(cfg.model.init_from, torch.device("cpu"))
        if src.size != size:
            raise TrainError(f"model.init_from {cfg.model.init_from}: its size {src.size} differs from model.* {size}")
        net.load_state_dict(src.state_dict())
    net.to(device).train()
    opt = torch.optim.AdamW(net.parameters(), lr=cfg.optim.lr, weight_decay=cfg.optim.weight_decay)
    sched = make_scheduler(opt, cfg)
    step = 0
    if state is not None:
        net.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        step = int(state["step"])
        torch.set_rng_state(state["rng"])
        log.info("resumed from %s at step %d", out / "last.pth", step)
    d = cfg.data
    start = (d.start_near_truth, d.start_noise_m, d.start_noise_deg)
    train_ds = ClipDataset(load_sequences(d, "train"), d.clip_len, d.max_gap, cfg.optim.steps, cfg.seed,
                           d.flow_min, d.flow_max, *start)
    val_ds = ClipDataset(load_sequences(d, "val"), d.clip_len, d.max_gap, cfg.val_clips, cfg.seed + 1_000_003,
                         d.flow_min, d.flow_max, *start)
    tlog = _Csv(out / "train_log.csv", TRAIN_COLUMNS, resume)
    vlog = _Csv(out / "val_log.csv", VAL_COLUMNS, resume)
    tb = _tensorboard(out) if cfg.tensorboard else None
    loader = torch.utils.data.DataLoader(train_ds, batch_size=1, sampler=StepSampler(step, cfg.optim.steps),
                                         collate_fn=first_item, num_workers=cfg.workers)
    bar = None
    if progress:
        bar = tqdm(total=cfg.optim.steps, initial=step, unit="step", desc="train update", dynamic_ncols=True)
    amp = cfg.optim.amp and device.type == "cuda"
    acc: list[dict] = []
    val = state.get("val", {}) if state is not None else {}
    t_last = time.perf_counter()

    def checkpoint(final: bool = False) -> None:
        obj = {"model": net.state_dict(), "net_size": size.to_dict(), "optimizer": opt.state_dict(),
               "scheduler": sched.state_dict(), "step": step, "config": to_dict(cfg), "command": command,
               "rng": torch.get_rng_state(), "val": val}
        _save(out / f"step_{step:06d}.pth", obj)
        _save(out / "last.pth", obj)
        olds = sorted(out.glob("step_*.pth"))[: -max(1, cfg.keep_checkpoints)]
        for p in olds:
            p.unlink(missing_ok=True)
        if final:
            _save(out / "model.pth", {"model": net.state_dict(), "net_size": size.to_dict(), "step": step,
                                      "config": to_dict(cfg), "command": command, "val": val})

    for clip in loader:
        un = unroll(net, clip, cfg.unroll, device, amp=amp)
        loss, parts = training_loss(un, clip_targets(clip, un, cfg.loss.occlusion_tol), cfg.loss)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"step {step}: non-finite loss {parts}")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg.optim.clip_grad > 0:
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.optim.clip_grad)
        parts["lr"] = opt.param_groups[0]["lr"]
        opt.step()
        sched.step()
        step += 1
        now = time.perf_counter()
        parts["s_per_step"] = now - t_last
        t_last = now
        acc.append(parts)
        if step % max(1, cfg.log_every) == 0 or step == cfg.optim.steps:
            row = {"step": step}
            for c in TRAIN_COLUMNS[1:]:
                vals = [a[c] for a in acc if c in a and not (isinstance(a[c], float) and math.isnan(a[c]))]
                row[c] = float(np.mean(vals)) if vals else float("nan")
            tlog.write(row)
            if tb is not None:
                for k, v in row.items():
                    if k != "step":
                        tb.add_scalar(f"train/{k}", v, step)
            acc = []
        if bar is not None:
            bar.set_postfix(loss=f"{parts['loss']:.3f}", epe=f"{parts['epe']:.2f}", refresh=False)
            bar.update(1)
        last = step == cfg.optim.steps
        if (cfg.val_every > 0 and step % cfg.val_every == 0) or last:
            val = validate(net, val_ds, cfg, device)
            vlog.write({"step": step, **val})
            if tb is not None:
                for k, v in val.items():
                    tb.add_scalar(f"val/{k}", v, step)
        if (cfg.checkpoint_every > 0 and step % cfg.checkpoint_every == 0) or last:
            checkpoint(final=last)
        if stop_after is not None and step >= stop_after and not last:
            checkpoint()
            break
    if bar is not None:
        bar.close()
    if tb is not None:
        tb.close()
    if step == cfg.optim.steps and not (out / "model.pth").is_file() and stop_after is None:
        checkpoint(final=True)
    return val


def _tensorboard(out: Path):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError as e:
        raise TrainError("tensorboard: true needs the tensorboard package (pip install tensorboard)") from e
    return SummaryWriter(str(out / "tensorboard"))


def _differences(a: dict, b: dict, defaults: Optional[dict] = None, prefix: str = "") -> list[str]:
    """Keys whose values differ between the stored config ``a`` and ``b``; a key missing from ``a`` (added to the
    config after that run started) counts as equal when ``b`` holds its default (``defaults``)."""
    keys = []
    defaults = defaults or {}
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if k not in a and k in defaults and vb == defaults[k]:
            continue
        if isinstance(va, dict) and isinstance(vb, dict):
            dk = defaults.get(k) if isinstance(defaults.get(k), dict) else {}
            keys += _differences(va, vb, dk, f"{prefix}{k}.")
        elif va != vb and (prefix or k not in RESUME_FREE_KEYS):
            keys.append(f"{prefix}{k}")
    return keys
