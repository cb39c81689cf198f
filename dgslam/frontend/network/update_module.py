"""DROID's update operator: ConvGRU over correlation + motion features, flow/weight heads, GraphAgg.

Names follow the public DROID-SLAM ``UpdateModule`` so its checkpoint loads strictly:
``corr_encoder`` (196 -> 128 -> 128), ``flow_encoder`` (4 -> 128 -> 64), ``weight`` and ``delta``
heads (128 -> 128 -> 2; index 2 is the output conv), ``gru`` = ConvGRU(128, 128 + 128 + 64),
``agg`` = GraphAgg (``conv1``, ``conv2``, ``eta``, ``upmask``).
"""
from __future__ import annotations

from typing import Optional

import torch
import torch.nn.functional as F
from torch import nn

from dgslam.frontend.network.gru import ConvGRU

Tensor = torch.Tensor

CORR_LEVELS = 4  # correlation pyramid levels
CORR_RADIUS = 3  # lookup radius (a 7 x 7 window per level)
CORR_PLANES = CORR_LEVELS * (2 * CORR_RADIUS + 1) ** 2  # 196 channels
ETA_SCALE = 0.01  # GraphAgg scales the softplus damping by this (DROID)
UPMASK_CHANNELS = 8 * 8 * 9  # convex-upsampling weights: 9 neighbours for each of 8 x 8 sub-pixels


class GradientClip(nn.Module):
    """Identity in the forward pass (DROID clips gradients here during training); no parameters."""

    def forward(self, x: Tensor) -> Tensor:
        return x


def scatter_mean(x: Tensor, index: Tensor, num: int) -> Tensor:
    """Mean of rows of x [E, ...] grouped by index [E] in [0, num) -> [num, ...]."""
    out = x.new_zeros((num,) + tuple(x.shape[1:]))
    out.index_add_(0, index, x)
    cnt = torch.bincount(index, minlength=num).to(x.dtype).clamp_min(1)
    return out / cnt.view(-1, *([1] * (x.dim() - 1)))


class GraphAgg(nn.Module):
    """Pools edge hidden states per source frame -> damping eta [U, h, w] and upmask [U, 576, h, w]."""

    def __init__(self, hidden: int = 128):
        super().__init__()
        self.conv1 = nn.Conv2d(hidden, hidden, 3, padding=1)
        self.conv2 = nn.Conv2d(hidden, hidden, 3, padding=1)
        self.relu = nn.ReLU(inplace=True)
        self.eta = nn.Sequential(nn.Conv2d(hidden, 1, 3, padding=1), GradientClip(), nn.Softplus())
        self.upmask = nn.Sequential(nn.Conv2d(hidden, UPMASK_CHANNELS, 1, padding=0))

    def forward(self, net: Tensor, ii: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """net [E, 128, h, w], ii [E] -> (eta [U, h, w], upmask [U, 576, h, w], unique ii [U] sorted)."""
        uniq, ix = torch.unique(ii, return_inverse=True)
        x = self.relu(self.conv1(net))
        x = scatter_mean(x, ix, uniq.numel())
        x = self.relu(self.conv2(x))
        eta = ETA_SCALE * self.eta(x)[:, 0]
        return eta, self.upmask(x), uniq


class UpdateModule(nn.Module):
    """One recurrent update of E edges (batch-free form of DROID's ``UpdateModule``).

    ``hidden``: GRU state and head widths (= the context encoder's half); ``corr_planes``: correlation channels
    (levels x (2 radius + 1)^2); ``corr_dim`` / ``flow_dim``: the two encoders' outputs. The defaults are
    ``droid.pth``'s (128, 196, 128, 64).
    """

    def __init__(self, hidden: int = 128, corr_planes: int = CORR_PLANES, corr_dim: int = 128, flow_dim: int = 64):
        super().__init__()
        c, f = corr_dim, flow_dim
        self.corr_encoder = nn.Sequential(
            nn.Conv2d(corr_planes, c, 1, padding=0), nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.flow_encoder = nn.Sequential(
            nn.Conv2d(4, c, 7, padding=3), nn.ReLU(inplace=True), nn.Conv2d(c, f, 3, padding=1), nn.ReLU(inplace=True)
        )
        self.weight = nn.Sequential(
            nn.Conv2d(hidden, hidden, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 2, 3, padding=1), GradientClip(), nn.Sigmoid()
        )
        self.delta = nn.Sequential(
            nn.Conv2d(hidden, hidden, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(hidden, 2, 3, padding=1), GradientClip()
        )
        self.gru = ConvGRU(hidden, hidden + c + f)
        self.agg = GraphAgg(hidden)

    def forward(self, net: Tensor, inp: Tensor, corr: Tensor, motion: Optional[Tensor] = None, ii: Optional[Tensor] = None):
        """net, inp [E, 128, h, w]; corr [E, 196, h, w]; motion [E, 4, h, w] (flow, residual; zeros if None).

        Returns (net [E, 128, h, w], delta [E, h, w, 2], weight [E, h, w, 2] in [0, 1]) and, when ii
        [E] is given, also (eta [U, h, w], upmask [U, 576, h, w], unique ii [U]).
        """
        if motion is None:
            motion = net.new_zeros(net.shape[0], 4, *net.shape[-2:])
        net = self.gru(net, inp, self.corr_encoder(corr), self.flow_encoder(motion))
        delta = self.delta(net).permute(0, 2, 3, 1)[..., :2].contiguous()
        weight = self.weight(net).permute(0, 2, 3, 1)[..., :2].contiguous()
        if ii is None:
            return net, delta, weight
        eta, upmask, uniq = self.agg(net, ii)
        return net, delta, weight, eta, upmask, uniq


def upsample_convex(data: Tensor, mask: Tensor) -> Tensor:
    """DROID's convex upsampling: data [U, h, w, D] with upmask [U, 576, h, w] -> [U, 8h, 8w, D].

    Each full-res sub-pixel is a softmax-weighted combination of the 3 x 3 cells around its cell.
    """
    U, h, w, D = data.shape
    m = torch.softmax(mask.reshape(U, 1, 9, 8, 8, h, w), dim=2)
    nb = F.unfold(data.permute(0, 3, 1, 2), [3, 3], padding=1).reshape(U, D, 9, 1, 1, h, w)
    up = (m * nb).sum(2)  # [U, D, 8, 8, h, w]
    return up.permute(0, 4, 2, 5, 3, 1).reshape(U, 8 * h, 8 * w, D)
