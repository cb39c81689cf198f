"""Config of ``scripts/train_update.py`` (``configs/train/*.yaml``; every key documented here)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from dgslam.train.data import TrainDataConfig
from dgslam.train.losses import LossConfig
from dgslam.train.unroll import UnrollConfig


@dataclass
class ModelConfig:
    base_dim: int = 32  # encoder stem channels (droid.pth: 32)
    feature_dim: int = 128  # feature encoder output (droid.pth: 128)
    context_dim: int = 128  # each half of the context encoder's output = GRU width (droid.pth: 128)
    corr_dim: int = 128  # correlation encoder output (droid.pth: 128)
    flow_dim: int = 64  # motion encoder output (droid.pth: 64)
    corr_levels: int = 4  # correlation pyramid levels (droid.pth: 4)
    corr_radius: int = 3  # correlation lookup radius (droid.pth: 3)
    init_from: str = ""  # a checkpoint to start from (droid.pth or one of ours; its size must match); "" = random init


@dataclass
class OptimConfig:
    steps: int = 1000  # training steps (one clip each)
    lr: float = 2.5e-4  # peak learning rate (AdamW)
    weight_decay: float = 1e-5  # AdamW weight decay
    schedule: Literal["onecycle", "cosine", "constant"] = "onecycle"  # learning-rate schedule over the steps
    warmup: float = 0.05  # onecycle: fraction of the steps rising to lr
    clip_grad: float = 1.0  # gradient-norm clipping (0 = off)
    amp: bool = True  # mixed precision (bfloat16 autocast of the network) on CUDA; ignored on CPU


@dataclass
class TrainConfig:
    seed: int = 0  # clip stream and initialisation seed
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    threads: int = 2  # torch CPU threads
    workers: int = 1  # DataLoader worker processes (0 = load in the training process)
    checkpoint_every: int = 100  # steps between checkpoints (and at the end)
    keep_checkpoints: int = 3  # step checkpoints kept besides last.pth (oldest removed)
    log_every: int = 10  # steps between log lines / CSV rows
    val_every: int = 200  # steps between validations (and at the end); 0 = only at the end
    val_clips: int = 8  # clips of the held-out seeds per validation
    tensorboard: bool = False  # also write TensorBoard scalars (needs the tensorboard package); the CSV is always written
    data: TrainDataConfig = field(default_factory=TrainDataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    unroll: UnrollConfig = field(default_factory=UnrollConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
