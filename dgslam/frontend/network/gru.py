"""DROID's convolutional GRU with a global (image-mean) context term."""
from __future__ import annotations

import torch
from torch import nn

Tensor = torch.Tensor


class ConvGRU(nn.Module):
    """Hidden state [B, h_planes, H, W]; inputs concatenated to ``i_planes`` channels.

    Gates z, r and candidate q from 3x3 convs of [net, inp], each plus a 1x1 conv of a gated
    spatial mean of the hidden state (``w``, ``convz_glo``, ``convr_glo``, ``convq_glo``).
    """

    def __init__(self, h_planes: int = 128, i_planes: int = 128):
        super().__init__()
        c = h_planes + i_planes
        self.convz = nn.Conv2d(c, h_planes, 3, padding=1)
        self.convr = nn.Conv2d(c, h_planes, 3, padding=1)
        self.convq = nn.Conv2d(c, h_planes, 3, padding=1)
        self.w = nn.Conv2d(h_planes, h_planes, 1)
        self.convz_glo = nn.Conv2d(h_planes, h_planes, 1)
        self.convr_glo = nn.Conv2d(h_planes, h_planes, 1)
        self.convq_glo = nn.Conv2d(h_planes, h_planes, 1)

    def forward(self, net: Tensor, *inputs: Tensor) -> Tensor:
        inp = torch.cat(inputs, dim=1)
        glo = (torch.sigmoid(self.w(net)) * net).mean(dim=(2, 3), keepdim=True)
        x = torch.cat([net, inp], dim=1)
        z = torch.sigmoid(self.convz(x) + self.convz_glo(glo))
        r = torch.sigmoid(self.convr(x) + self.convr_glo(glo))
        q = torch.tanh(self.convq(torch.cat([r * net, inp], dim=1)) + self.convq_glo(glo))
        return (1 - z) * net + z * q
