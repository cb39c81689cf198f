"""DROID's feature and context encoders: a residual CNN from RGB to 1/8-resolution features.

Module names and shapes follow the public DROID-SLAM ``BasicEncoder`` (so its checkpoint loads):
conv1 (7x7, stride 2, 32 ch) -> norm1 -> relu1 -> layer1 (32, stride 1) -> layer2 (64, stride 2)
-> layer3 (128, stride 2) -> conv2 (1x1 to ``output_dim``). Each layer is two residual blocks.
"""
from __future__ import annotations

import torch
from torch import nn

Tensor = torch.Tensor

BASE_DIM = 32  # channels after the stem


def make_norm(kind: str, channels: int) -> nn.Module:
    """'instance' (no affine, no running stats: no parameters), 'group', 'batch' or 'none'."""
    if kind == "instance":
        return nn.InstanceNorm2d(channels)
    if kind == "group":
        return nn.GroupNorm(num_groups=channels // 8, num_channels=channels)
    if kind == "batch":
        return nn.BatchNorm2d(channels)
    if kind == "none":
        return nn.Sequential()
    raise ValueError(f"unknown norm {kind!r}: expected instance|group|batch|none")


class ResidualBlock(nn.Module):
    """Two 3x3 convs with norm + ReLU and a skip (1x1 strided conv + norm when ``stride != 1``)."""

    def __init__(self, in_planes: int, planes: int, norm: str, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, 3, padding=1, stride=stride)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.norm1 = make_norm(norm, planes)
        self.norm2 = make_norm(norm, planes)
        if stride != 1:
            self.norm3 = make_norm(norm, planes)
            self.downsample = nn.Sequential(nn.Conv2d(in_planes, planes, 1, stride=stride), self.norm3)
        else:
            self.downsample = None

    def forward(self, x: Tensor) -> Tensor:
        y = self.relu(self.norm1(self.conv1(x)))
        y = self.relu(self.norm2(self.conv2(y)))
        if self.downsample is not None:
            x = self.downsample(x)
        return self.relu(x + y)


class BasicEncoder(nn.Module):
    """Image [B, N, 3, H, W] (normalised) -> features [B, N, output_dim, H/8, W/8]."""

    def __init__(self, output_dim: int = 128, norm: str = "batch", base_dim: int = BASE_DIM):
        super().__init__()
        self.norm_fn = norm
        b = base_dim
        self.norm1 = make_norm(norm, b) if norm != "group" else nn.GroupNorm(8, b)
        self.conv1 = nn.Conv2d(3, b, 7, stride=2, padding=3)
        self.relu1 = nn.ReLU(inplace=True)
        self.layer1 = self._layer(b, b, norm, 1)
        self.layer2 = self._layer(b, 2 * b, norm, 2)
        self.layer3 = self._layer(2 * b, 4 * b, norm, 2)
        self.conv2 = nn.Conv2d(4 * b, output_dim, 1)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")

    @staticmethod
    def _layer(cin: int, cout: int, norm: str, stride: int) -> nn.Sequential:
        return nn.Sequential(ResidualBlock(cin, cout, norm, stride), ResidualBlock(cout, cout, norm, 1))

    def forward(self, x: Tensor) -> Tensor:
        B, N, C, H, W = x.shape
        x = self.relu1(self.norm1(self.conv1(x.reshape(B * N, C, H, W))))
        x = self.conv2(self.layer3(self.layer2(self.layer1(x))))
        return x.reshape(B, N, *x.shape[1:])
