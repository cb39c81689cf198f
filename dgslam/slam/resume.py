"""``--resume``: the checkpoint a run continues from, refused (with the keys that differ) when its config is not the
run's."""
from __future__ import annotations

from typing import Any

from dgslam.config import to_dict
from dgslam.slam import checkpoint
from dgslam.slam.config import SLAMConfig

# config keys that may differ between a run and its resumption: they change where files go, what is logged and how
# the work is spread over threads, never a result (dgslam.slam.config.PipelineConfig says which are exact)
RESUME_FREE_KEYS = (
    "output.dir", "output.log_level", "output.save_every", "output.checkpoint_every",
    "slam.pipelined", "slam.prefetch_frames", "slam.refill_threads",
)



def read_resume_checkpoint(cfg: SLAMConfig) -> checkpoint.Checkpoint:
    """The last checkpoint in ``cfg.output.dir``; :class:`~dgslam.slam.checkpoint.CheckpointError` when there is none
    or it was written with another config (naming the keys that differ)."""
    ck = checkpoint.read(cfg.output.dir)
    diff = config_differences(ck.config, to_dict(cfg))
    if diff:
        raise checkpoint.CheckpointError(
            f"cannot resume {cfg.output.dir}: its checkpoint was written with another config; keys that differ "
            f"(checkpoint -> now): " + "; ".join(diff))
    return ck


def _flatten(d: Any, prefix: str = "") -> dict[str, Any]:
    if not isinstance(d, dict):
        return {prefix.rstrip("."): d}
    out: dict[str, Any] = {}
    for k, v in d.items():
        out.update(_flatten(v, f"{prefix}{k}."))
    return out


def config_differences(saved: dict, current: dict, free: tuple[str, ...] = RESUME_FREE_KEYS) -> list[str]:
    """``key: saved -> current`` for every config key that differs (keys in ``free`` may differ)."""
    a, b = _flatten(saved), _flatten(current)
    out = []
    for k in sorted(set(a) | set(b)):
        if k in free:
            continue
        va, vb = a.get(k, "<absent>"), b.get(k, "<absent>")
        if va != vb:
            out.append(f"{k}: {va!r} -> {vb!r}")
    return out
