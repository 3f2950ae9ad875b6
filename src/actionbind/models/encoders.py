"""Object extractors and the object MLP: the C-SWM encoder E (Kipf et al., 2020, §2.1; Biza et al., 2022, §3).

An image [B, C, H, W] becomes K feature maps, one per slot (channel k is slot k's map, sigmoid output), and a
shared MLP turns each flattened map into a D-dim slot embedding. Layer order is Conv -> BatchNorm -> activation
everywhere. The fast forms (patch matmul, channels-last, fused kernels) are in :mod:`actionbind.kernels.cswm`.
"""

from __future__ import annotations

import torch
from torch import nn

from actionbind.models import dispatch
from actionbind.models.layers import Stack, full_precision, mlp


def object_extractor(kind: str, in_channels: int, num_slots: int, hidden: int = 32) -> Stack:
    """CNN from an image to K slot maps. ``kind``: small (5x5 maps), medium (10x10) or large (full size)."""
    if kind == "small":
        return Stack(nn.Conv2d(in_channels, hidden, 10, stride=10), nn.BatchNorm2d(hidden), nn.ReLU(),
                     nn.Conv2d(hidden, num_slots, 1), nn.Sigmoid())
    if kind == "medium":
        return Stack(nn.Conv2d(in_channels, hidden, 9, padding=4), nn.BatchNorm2d(hidden), nn.LeakyReLU(0.01),
                     nn.Conv2d(hidden, num_slots, 5, stride=5), nn.Sigmoid())
    if kind == "large":
        layers: list[nn.Module] = []
        for i in range(3):
            layers += [nn.Conv2d(in_channels if i == 0 else hidden, hidden, 3, padding=1), nn.BatchNorm2d(hidden),
                       nn.ReLU()]
        return Stack(*layers, nn.Conv2d(hidden, num_slots, 3, padding=1), nn.Sigmoid())
    raise ValueError(f"unknown encoder {kind!r}; expected one of small, medium, large")


def map_size(kind: str, image_size: int) -> int:
    """Side length of a slot map produced by ``object_extractor(kind)`` on a square image."""
    return {"small": image_size // 10, "medium": image_size // 5, "large": image_size}[kind]


class Encoder(nn.Module):
    """Image -> slots. The last Linear runs in fp32 so slot embeddings never pass through bf16.

    Args:
        kind: object extractor, small (Shapes), medium (Atari) or large (Cubes).
        in_channels: channels of one observation; image_size: its side length.
        num_slots: K, one feature map and one embedding per slot; embed_dim: D.
        hidden: width of the object MLP; cnn_hidden: channels of the extractor CNN.
    """

    def __init__(self, kind: str, in_channels: int, image_size: int, num_slots: int, embed_dim: int,
                 hidden: int = 512, cnn_hidden: int = 32):
        super().__init__()
        self.cnn = object_extractor(kind, in_channels, num_slots, cnn_hidden)
        side = map_size(kind, image_size)
        self.mlp = mlp(side * side, hidden, embed_dim)
        self.num_slots = num_slots
        self.kernels = "eager"
        """The kernels mode (:func:`actionbind.kernels.set_kernels`): ``reference`` runs :meth:`plain_extract` and
        :meth:`plain_embed`."""

    def extract(self, obs: torch.Tensor) -> torch.Tensor:
        """Slot maps [B, K, h, w] of float obs [B, C, H, W] in [0, 1] or uint8 obs in [0, 255]."""
        return dispatch.implementation(self, "encoder.extract", self.plain_extract)(obs)

    def plain_extract(self, obs: torch.Tensor) -> torch.Tensor:
        """:meth:`extract` as written: the Conv2d stack on NCHW frames."""
        if obs.dtype == torch.uint8:
            obs = obs.to(torch.float32, memory_format=torch.contiguous_format).div_(255.0)   # [B, C, H, W]
        return self.cnn(obs)                                    # [B, K, h, w]

    def embed(self, maps: torch.Tensor) -> torch.Tensor:
        """Slot embeddings [B, K, D] fp32 from the flattened maps [B, K, h*w]: the object MLP."""
        return dispatch.implementation(self, "encoder.embed", self.plain_embed)(maps)

    def plain_embed(self, maps: torch.Tensor) -> torch.Tensor:
        """:meth:`embed` as written, the last Linear in fp32."""
        h = full_precision(self.mlp.hidden(maps))               # [B, K, H]
        with torch.autocast(h.device.type, enabled=False):
            return self.mlp.last(h)                             # [B, K, D] fp32

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """obs [B, C, H, W] -> slots [B, K, D] fp32."""
        return self.embed(self.extract(obs).flatten(2))        # [B, K, D]
