"""DROID-SLAM's network (``fnet``, ``cnet``, ``update``), loadable from the public ``droid.pth``."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from dgslam.frontend.network.extractor import BasicEncoder
from dgslam.frontend.network.update_module import UpdateModule

Tensor = torch.Tensor

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # RGB; DROID normalises its inputs with these
IMAGENET_STD = (0.229, 0.224, 0.225)
FEATURE_DIM = 128  # fnet output channels
CONTEXT_DIM = 128  # cnet output is split into hidden (tanh) and input (relu) halves of this size


@dataclass(frozen=True)
class NetSize:
    """The network's widths; the defaults are the public ``droid.pth``'s. A trained checkpoint records its size
    (``dgslam/train``), so the loader builds the matching network.

    base_dim: encoder stem channels (layers have base, 2 base, 4 base); feature_dim: ``fnet`` output; context_dim:
    each half of ``cnet``'s output (GRU state and input; the update module's width); corr_dim / flow_dim: the
    update's correlation and motion encoder outputs; corr_levels / corr_radius: the correlation pyramid.
    """

    base_dim: int = 32
    feature_dim: int = FEATURE_DIM
    context_dim: int = CONTEXT_DIM
    corr_dim: int = 128
    flow_dim: int = 64
    corr_levels: int = 4
    corr_radius: int = 3

    @property
    def corr_planes(self) -> int:
        return self.corr_levels * (2 * self.corr_radius + 1) ** 2

    def to_dict(self) -> dict:
        return asdict(self)


class DroidNet(nn.Module):
    """Feature encoder ``fnet`` (128, instance norm), context encoder ``cnet`` (256, no norm), ``update`` (the
    widths of ``size``; the defaults are ``droid.pth``'s)."""

    def __init__(self, size: NetSize = NetSize()):
        super().__init__()
        self.size = size
        self.fnet = BasicEncoder(output_dim=size.feature_dim, norm="instance", base_dim=size.base_dim)
        self.cnet = BasicEncoder(output_dim=2 * size.context_dim, norm="none", base_dim=size.base_dim)
        self.update = UpdateModule(hidden=size.context_dim, corr_planes=size.corr_planes, corr_dim=size.corr_dim,
                                   flow_dim=size.flow_dim)

    @staticmethod
    def normalize(images: Tensor) -> Tensor:
        """RGB [N, 3, H, W] in [0, 1] -> ImageNet-normalised (what DROID feeds its encoders)."""
        mean = torch.tensor(IMAGENET_MEAN, dtype=images.dtype, device=images.device)[:, None, None]
        std = torch.tensor(IMAGENET_STD, dtype=images.dtype, device=images.device)[:, None, None]
        return (images - mean) / std

    def extract_features(self, images: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """RGB [N, 3, H, W] in [0, 1] (H, W divisible by 8) -> (fmap [N, feature_dim, H/8, W/8], net, inp, each
        [N, context_dim, H/8, W/8])."""
        x = self.normalize(images)[None]
        fmap = self.fnet(x)[0]
        c = self.size.context_dim
        net, inp = self.cnet(x)[0].split([c, c], dim=1)
        return fmap, torch.tanh(net), torch.relu(inp)
