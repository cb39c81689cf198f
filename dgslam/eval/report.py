"""A run's figures in one picture: ``report.png`` and ``report.html`` in its run folder (matplotlib, Agg).

What it shows, all read back from the run folder (nothing from the live run, so ``write_report`` works on any
finished, interrupted or failed folder):

* the estimated trajectory against ground truth (``traj_gt.txt``, written by the evaluation) in a top (x-y) and a
  side (x-z) view, the estimate aligned as ``eval.align`` says and coloured by its error; without ground truth the
  estimate alone;
* the error over time, shaded red where tracking was lost (``metrics.json`` ``loss_times``) and orange after each
  keyframe whose motion mask covered more than ``large_mask`` of the image;
* the dynamic (masked) fraction per keyframe (``keyframe_dynamic``);
* a strip of keyframes: input, motion mask and the map's render (``keyframes/<frame>_{input,mask,render}.png``);
* the numbers of ``metrics.json``.

``report.html`` shows the picture, the numbers as a table, and links every file of the folder.
"""
from __future__ import annotations

import html
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np
import yaml

from dgslam.eval import ate, read_trajectory
from dgslam.eval.plots import _pyplot, _save, draw_ate_error, draw_trajectory
from dgslam.utils.io import write_text_atomic

log = logging.getLogger("dgslam.viz")

REPORT_PNG = "report.png"
REPORT_HTML = "report.html"


@dataclass
class Report:
    """What :func:`write_report` wrote: the files and the labels shown (``ate``: e.g. ``"ATE RMSE 1.37 cm"``)."""

    png: Path
    html: Path
    labels: dict = field(default_factory=dict)
    ate_rmse_m: Optional[float] = None  # recomputed from traj_est.txt and traj_gt.txt (None without ground truth)


def ate_label(rmse_m: Optional[float]) -> str:
    return "ATE: no ground truth" if rmse_m is None else f"ATE RMSE {rmse_m * 100:.2f} cm"


def _read_config(run_dir: Path) -> dict:
    p = run_dir / "config.yaml"
    try:
        return yaml.safe_load(p.read_text()) or {} if p.is_file() else {}
    except (OSError, yaml.YAMLError) as e:
        log.warning("report: %s unreadable (%s); evaluation defaults used", p, e)
        return {}


def _ate_of(run_dir: Path, cfg: dict):
    """ATE result of the folder's ``traj_est.txt`` against ``traj_gt.txt`` (None where either is missing or too
    short)."""
    est_p, gt_p = run_dir / "traj_est.txt", run_dir / "traj_gt.txt"
    if not (est_p.is_file() and gt_p.is_file()):
        return None
    ev = cfg.get("eval") or {}
    try:
        return ate(read_trajectory(gt_p), read_trajectory(est_p), align=ev.get("align", "se3"),
                   max_dt=float(ev.get("max_dt", 0.02)))
    except ValueError as e:
        log.warning("report: no ATE plot (%s)", e)
        return None


def _strip_ids(run_dir: Path, count: int) -> list[int]:
    kd = run_dir / "keyframes"
    ids = sorted({int(p.name.split("_")[0]) for p in kd.glob("*_input.png")}) if kd.is_dir() else []
    if len(ids) <= count:
        return ids
    return [ids[i] for i in np.linspace(0, len(ids) - 1, count).round().astype(int)]


def _numbers(m: dict) -> list[tuple[str, str]]:
    """``metrics.json`` as (name, value) rows, the important ones first."""
    def f(v, spec):
        return "-" if v is None else format(v, spec)

    rows = [("status", str(m.get("status", "-"))),
            ("frames", f"{m.get('frames', '-')} of {m.get('frames_total', '-')}"),
            ("keyframes", str(m.get("keyframes", "-"))),
            ("Gaussians", str(m.get("num_gaussians", "-"))),
            ("ATE RMSE", "-" if m.get("ate_rmse_m") is None else f"{m['ate_rmse_m'] * 100:.2f} cm"),
            ("PSNR / SSIM (static)", f"{f(m.get('psnr'), '.2f')} dB / {f(m.get('ssim'), '.3f')}"),
            ("frames/s", f(m.get("fps"), ".2f")),
            ("peak memory", f"{f(m.get('peak_mb'), '.0f')} MiB"),
            ("frames lost", str(m.get("frames_lost", 0))),
            ("relocalisations", str(m.get("relocalisations", 0))),
            ("mean dynamic fraction", f(m.get("mean_dynamic_fraction"), ".3f"))]
    rec = m.get("recon")
    if rec:
        rows.append(("recon acc / comp / ratio", f"{rec['acc_cm']:.2f} cm / {rec['comp_cm']:.2f} cm / "
                                                 f"{rec['comp_ratio']:.1f} %"))
    tr = m.get("tracking") or {}
    if tr:
        rows.append(("fine tracking", f"{tr.get('refined')} refined, {tr.get('kept_coarse')} kept coarse"))
    if m.get("error"):
        rows.append(("error", str(m["error"])[:120]))
    return rows


def write_report(run_dir: str | Path, large_mask: float = 0.2, strip: int = 6) -> Report:
    """Write ``report.png`` and ``report.html`` into ``run_dir`` (atomically) from what the folder holds.

    ``large_mask``: a keyframe whose dynamic fraction exceeds it shades the error plot (orange) up to the next
    keyframe; ``strip``: keyframes shown (evenly spread over those with images).
    """
    import matplotlib.image as mpimg

    run_dir = Path(run_dir)
    mpath = run_dir / "metrics.json"
    m = json.loads(mpath.read_text()) if mpath.is_file() else {}
    cfg = _read_config(run_dir)
    res = _ate_of(run_dir, cfg)
    plt = _pyplot()
    ids = _strip_ids(run_dir, strip)
    fig = plt.figure(figsize=(16, 13 if ids else 9.5))
    gs = fig.add_gridspec(4 if ids else 3, 3, height_ratios=[3, 1.6, 1.2, 3.2][: 4 if ids else 3], hspace=0.45, wspace=0.25)
    labels = {"ate": ate_label(m.get("ate_rmse_m")), "title": f"{run_dir.name}: {m.get('sequence', '')}"}

    # trajectory views
    for col, (ij, name) in enumerate([((0, 1), "top view (x-y)"), ((0, 2), "side view (x-z)")]):
        ax = fig.add_subplot(gs[0, col])
        if res is not None:
            sc = draw_trajectory(ax, res, ij, title=name)
            if col == 1:
                fig.colorbar(sc, ax=ax, shrink=0.85, label="ATE [m]")
            else:
                ax.legend(loc="best", fontsize=8)
        else:
            est = _read_positions(run_dir / "traj_est.txt")
            if est is not None:
                ax.plot(est[:, ij[0]], est[:, ij[1]], color="C0", lw=1.2, label="estimate")
                ax.set_aspect("equal", adjustable="datalim")
                ax.legend(loc="best", fontsize=8)
            ax.set_xlabel(f"{'xyz'[ij[0]]} [m]")
            ax.set_ylabel(f"{'xyz'[ij[1]]} [m]")
            ax.set_title(name + " (no ground truth)")
            ax.grid(alpha=0.3)

    # the numbers
    ax = fig.add_subplot(gs[0, 2])
    ax.axis("off")
    rows = _numbers(m)
    ax.text(0.0, 1.0, "\n".join(f"{k:<24s} {v}" for k, v in rows), family="monospace", fontsize=9, va="top",
            transform=ax.transAxes)
    ax.set_title(labels["ate"], fontsize=12, loc="left")

    # error over time, shaded where lost / masks large
    kdyn = [tuple(x) for x in (m.get("keyframe_dynamic") or [])]
    spans = [(a, b, "C3", "tracking lost") for a, b in (m.get("loss_times") or [])]
    for i, (_, t, frac) in enumerate(kdyn):
        if frac > large_mask:
            t_next = kdyn[i + 1][1] if i + 1 < len(kdyn) else t
            spans.append((t, t_next, "C1", f"dynamic fraction > {large_mask:g}"))
    ax = fig.add_subplot(gs[1, :])
    t0 = None
    if res is not None:
        t0 = float(res.timestamps[0])
        draw_ate_error(ax, res, t0=t0, spans=spans)
        ax.set_title("error over time")
    else:
        ax.text(0.5, 0.5, "no ground truth: no error over time", ha="center", va="center", transform=ax.transAxes)
        ax.axis("off")

    # dynamic fraction per keyframe
    ax = fig.add_subplot(gs[2, :])
    if kdyn:
        t = np.array([x[1] for x in kdyn])
        base = t0 if t0 is not None else float(t[0])
        ax.plot(t - base, [x[2] for x in kdyn], "o-", ms=3, lw=1, color="C1")
        ax.axhline(large_mask, color="0.5", ls=":", lw=1)
        for a, b, _, _ in [s for s in spans if s[2] == "C3"]:
            ax.axvspan(a - base, b - base, color="C3", alpha=0.25, lw=0)
        ax.set_ylim(0, max(0.05, 1.1 * max(x[2] for x in kdyn)))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("dynamic fraction")
    ax.set_title("motion mask: fraction of each keyframe masked as dynamic")
    ax.grid(alpha=0.3)

    # keyframe strip
    if ids:
        sub = gs[3, :].subgridspec(3, len(ids), hspace=0.05, wspace=0.03)
        for j, k in enumerate(ids):
            for i, kind in enumerate(("input", "mask", "render")):
                ax = fig.add_subplot(sub[i, j])
                p = run_dir / "keyframes" / f"{k:06d}_{kind}.png"
                if p.is_file():
                    img = mpimg.imread(str(p))
                    ax.imshow(img, cmap="gray" if img.ndim == 2 else None, vmin=0, vmax=1)
                ax.set_xticks([])
                ax.set_yticks([])
                if i == 0:
                    ax.set_title(f"keyframe {k}", fontsize=8)
                if j == 0:
                    ax.set_ylabel(kind, fontsize=8)
    fig.suptitle(labels["title"] + "   " + labels["ate"], fontsize=13)
    png = _save(fig, run_dir / REPORT_PNG)
    plt.close(fig)
    page = _html(run_dir, rows, labels)
    write_text_atomic(run_dir / REPORT_HTML, page)
    return Report(png=png, html=run_dir / REPORT_HTML, labels=labels,
                  ate_rmse_m=None if res is None else float(res.stats["rmse"]))


def _read_positions(path: Path) -> Optional[np.ndarray]:
    try:
        return read_trajectory(path).poses[:, :3, 3] if path.is_file() else None
    except ValueError:
        return None


def _html(run_dir: Path, rows: list[tuple[str, str]], labels: dict) -> str:
    files = sorted(p for p in run_dir.rglob("*") if p.is_file() and not p.name.startswith(".")
                   and "checkpoint" not in p.relative_to(run_dir).parts and "spill" not in p.relative_to(run_dir).parts)
    links = "\n".join(f'<li><a href="{html.escape(str(p.relative_to(run_dir)))}">{html.escape(str(p.relative_to(run_dir)))}'
                      f"</a> ({p.stat().st_size / 1024:.0f} KiB)</li>" for p in files if p.name != REPORT_HTML)
    table = "\n".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"""<!doctype html>
<html><head><meta charset="utf-8"><title>{html.escape(labels['title'])}</title>
<style>body{{font-family:sans-serif;margin:1.5em}} th{{text-align:left;padding-right:1em}} img{{max-width:100%}}</style>
</head><body>
<h1>{html.escape(labels['title'])}</h1>
<p id="ate">{html.escape(labels['ate'])}</p>
<img src="{REPORT_PNG}" alt="run report">
<h2>Numbers (metrics.json)</h2>
<table>{table}</table>
<h2>Files</h2>
<ul>{links}</ul>
</body></html>
"""
