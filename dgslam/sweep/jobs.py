"""Side-by-side SLAM benchmark: variants x sequences, each run in its own process (clean peak memory).

Variants (config overrides on top of a sequence's SLAM config):

* ``full``: DG-SLAM as configured;
* ``no_masks``: no motion mask (depth warp and semantic prior off), the static-scene assumption of SplaTAM/MonoGS;
* ``coarse_only``: the front end's poses alone (no fine tracking), DROID-style VO;
* ``fine_only``: a constant-velocity start refined by Gaussian tracking alone (no front end).
"""
from __future__ import annotations

from pathlib import Path
from typing import Optional

from dgslam.config import parse_override
from dgslam.data.cameras import camera_from_name
from dgslam.sweep.runner import Task, finished_row, run_task

VARIANTS: dict[str, list[str]] = {
    "full": [],
    "no_masks": ["masks.use_depth_warp=false", "masks.use_semantic=false"],
    "coarse_only": ["tracking.enabled=false"],
    "fine_only": ["frontend.enabled=false"],
}
SLAM_SECTIONS = ("seed", "device", "data", "masks", "frontend", "tracking", "mapping", "render", "eval", "output", "slam")
ROOT = Path(__file__).resolve().parents[2]
# the working resolution of every benchmark run (as configs/synthetic_slam/synthetic.yaml): front end at 320x240,
# Gaussian map and fine tracking at 160x120
TUM_OVERRIDES = ["data.dataset=tum", "data.root=/", "data.resize=[320, 240]", "mapping.downscale=2", "tracking.downscale=2"]


def split_sets(sets: list[str]) -> tuple[list[str], list[str]]:
    """``--set`` items -> (SLAM config overrides, generator overrides). ``seed=N`` is the generator's seed."""
    slam, gen = [], []
    for s in sets:
        parts, _ = parse_override(s)
        if parts == ["seed"]:
            slam.append("data.synthetic_seed=" + s.split("=", 1)[1])
        elif parts[0] in SLAM_SECTIONS:
            slam.append(s)
        else:
            gen.append(s)
    return slam, gen


def synthetic_job(preset: str, frames: int, slam_sets: list[str], gen_sets: list[str]) -> tuple[str, Path, list[str]]:
    cfg = ROOT / "configs" / "synthetic_slam" / f"{preset}.yaml"
    if not cfg.is_file():
        raise FileNotFoundError(f"no SLAM config for preset {preset!r}: {cfg}")
    ov = [f"data.synthetic_frames={frames}"] if frames > 0 else []
    if gen_sets:
        ov.append("data.synthetic_overrides=[" + ", ".join(gen_sets) + "]")
    return f"synthetic/{preset}", cfg, ov + slam_sets


def tum_job(path: str, camera: Optional[str], frames: int, slam_sets: list[str]) -> tuple[str, Path, list[str]]:
    p = Path(path).resolve()
    if not p.is_dir():
        raise FileNotFoundError(f"--tum {path}: not a folder")
    cam = camera or camera_from_name(p)
    if cam is None:
        raise ValueError(f"--tum {path}: cannot tell the camera from the path; pass --camera fr1|fr2|fr3|FX,FY,CX,CY")
    ov = TUM_OVERRIDES + [f"data.sequence={p}", f"data.camera='{cam}'"]
    if (p / "semantic_mask").is_dir():  # a binary precomputed prior named like the colour frames
        ov += ["masks.semantic.provider=precomputed", "masks.semantic.folder=semantic_mask", "masks.semantic.format=binary"]
    else:
        ov += ["masks.semantic.provider=none"]
    if frames > 0:
        ov.append(f"data.end={frames}")
    return f"tum/{p.name}", ROOT / "configs" / "base.yaml", ov + slam_sets


def bench_task(variant: str, sequence: str, config: Path, overrides: list[str], out_dir: Path, timeout: float,
               threads: Optional[int] = None):
    """The :class:`dgslam.sweep.Task` of one benchmark run: ``variant``'s overrides on top of the sequence's, run
    folder ``out_dir/<variant>/<sequence>``."""
    return Task(sequence=sequence, variant=variant, config=str(config), overrides=[*overrides, *VARIANTS[variant]],
                out=str(Path(out_dir) / variant / sequence.replace("/", "_")), timeout_s=timeout, threads=threads)


def run_one(variant: str, sequence: str, config: Path, overrides: list[str], out_dir: Path, timeout: float,
            threads: Optional[int] = None, reuse: bool = False) -> dict:
    """One run of ``dgslam run`` in a subprocess -> a benchmark row (dgslam/sweep/runner.py; always run, never
    skipped as finished: a benchmark measures, unless ``reuse``).

    ``threads``: OMP/MKL threads of the run (its environment; None = inherited). ``reuse``: take the row of a
    finished run of the same task in its folder where there is one (scores computed from run folders only).
    """
    task = bench_task(variant, sequence, config, overrides, out_dir, timeout, threads)
    return (finished_row(task) if reuse else None) or run_task(task)


def fmt(v, spec):
    return "-" if v is None else format(v, spec)


def stage_ms(row: dict) -> str:
    """``front / mask / fine / map (wait) / finish`` milliseconds per frame of a row (``-`` without timing); ``map`` is
    the mapping work (in the worker thread when pipelined), ``wait`` the time the loop waited for it."""
    t, n = row.get("timing_s") or {}, row.get("frames")
    if not t or not n:
        return "-"
    ms = {k: f"{1000 * t.get(k, 0.0) / n:.0f}" for k in ("frontend", "masks", "tracking", "mapping", "finish", "mapping_wait")}
    return f"{ms['frontend']} / {ms['masks']} / {ms['tracking']} / {ms['mapping']} ({ms['mapping_wait']}) / {ms['finish']}"


def rpe_median(row: dict) -> str:
    """``deg / mm``: a row's median RPE over consecutive frames (``-`` without one)."""
    r, t = row.get("rpe_rot_deg_median"), row.get("rpe_trans_m_median")
    return "-" if r is None or t is None else f"{r:.3f} / {1000 * t:.2f}"


def table(rows: list[dict]) -> str:
    """Markdown table with, per sequence, each variant's ATE as a ratio to ``full``; the last column the median RPE
    over consecutive frames (rotation degrees / translation mm)."""
    full = {r["sequence"]: r["ate_rmse_m"] for r in rows if r["variant"] == "full"}
    head = ("| variant | sequence | frames | ATE RMSE (cm) | ATE / full | acc (cm) | comp (cm) | comp ratio (%) | "
            "PSNR (dB) | fps | setup s | peak MB | kf | front / mask / fine / map (wait) / finish ms per frame | "
            "RPE med deg / mm |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        f = full.get(r["sequence"])
        ratio = r["ate_rmse_m"] / f if (f and r["ate_rmse_m"] is not None) else None
        lines.append(
            f"| {r['variant']} | {r['sequence']} | {fmt(r['frames'], 'd')} | "
            f"{fmt(None if r['ate_rmse_m'] is None else r['ate_rmse_m'] * 100, '.2f')} | {fmt(ratio, '.2f')} | "
            f"{fmt(r['acc_cm'], '.2f')} | {fmt(r['comp_cm'], '.2f')} | {fmt(r['comp_ratio'], '.1f')} | "
            f"{fmt(r['psnr'], '.2f')} | {fmt(r['fps'], '.2f')} | {fmt(r.get('setup_s'), '.1f')} | {fmt(r['peak_mb'], '.0f')} | "
            f"{fmt(r.get('keyframes'), 'd')} | {stage_ms(r)} | {rpe_median(r)} |"
        )
    return "\n".join(lines)
