"""DROID-SLAM's network (``fnet``, ``cnet``, ``update``), loadable from the public ``droid.pth``."""
from __future__ import annotations

import torch
from torch import nn

from dgslam.frontend.network.extractor import BasicEncoder
from dgslam.frontend.network.update_module import UpdateModule

Tensor = torch.Tensor

IMAGENET_MEAN = (0.485, 0.456, 0.406)  # RGB; DROID normalises its inputs with these
IMAGENET_STD = (0.229, 0.224, 0.225)
FEATURE_DIM = 128  # fnet output channels
CONTEXT_DIM = 128  # cnet output is split into hidden (tanh) and input (relu) halves of this size


class DroidNet(nn.Module):
    """Feature encoder ``fnet`` (128, instance norm), context encoder ``cnet`` (256, no norm), ``update``."""

    def __init__(self):
        super().__init__()
        self.fnet = BasicEncoder(output_dim=FEATURE_DIM, norm="instance")
        self.cnet = BasicEncoder(output_dim=2 * CONTEXT_DIM, norm="none")
        self.update = UpdateModule()

    @staticmethod
    def normalize(images: Tensor) -> Tensor:
        """RGB [N, 3, H, W] in [0, 1] -> ImageNet-normalised (what DROID feeds its encoders)."""
        mean = torch.tensor(IMAGENET_MEAN, dtype=images.dtype, device=images.device)[:, None, None]
        std = torch.tensor(IMAGENET_STD, dtype=images.dtype, device=images.device)[:, None, None]
        return (images - mean) / std

    def extract_features(self, images: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """RGB [N, 3, H, W] in [0, 1] (H, W divisible by 8) -> (fmap, net, inp), each [N, 128, H/8, W/8]."""
        x = self.normalize(images)[None]
        fmap = self.fnet(x)[0]
        net, inp = self.cnet(x)[0].split([CONTEXT_DIM, CONTEXT_DIM], dim=1)
        return fmap, torch.tanh(net), torch.relu(inp)
