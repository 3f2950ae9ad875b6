"""Object extractors and the object MLP: the C-SWM encoder E (Kipf et al., 2020, §2.1; Biza et al., 2022, §3).

An image [B, C, H, W] becomes K feature maps, one per slot (channel k is slot k's map, sigmoid output), and a
shared MLP turns each flattened map into a D-dim slot embedding. Layer order is Conv -> BatchNorm -> activation
everywhere.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from actionbind import kernels
from actionbind.kernels import batchnorm, edge, mlp as kmlp
from actionbind.models.layers import mlp
from actionbind.precision import compute_dtype


def object_extractor(kind: str, in_channels: int, num_slots: int, hidden: int = 32) -> nn.Sequential:
    """CNN from an image to K slot maps. ``kind``: small (5x5 maps), medium (10x10) or large (full size)."""
    if kind == "small":
        return nn.Sequential(nn.Conv2d(in_channels, hidden, 10, stride=10), nn.BatchNorm2d(hidden), nn.ReLU(),
                             nn.Conv2d(hidden, num_slots, 1), nn.Sigmoid())
    if kind == "medium":
        return nn.Sequential(nn.Conv2d(in_channels, hidden, 9, padding=4), nn.BatchNorm2d(hidden),
                             nn.LeakyReLU(0.01), nn.Conv2d(hidden, num_slots, 5, stride=5), nn.Sigmoid())
    if kind == "large":
        layers: list[nn.Module] = []
        for i in range(3):
            layers += [nn.Conv2d(in_channels if i == 0 else hidden, hidden, 3, padding=1), nn.BatchNorm2d(hidden),
                       nn.ReLU()]
        return nn.Sequential(*layers, nn.Conv2d(hidden, num_slots, 3, padding=1), nn.Sigmoid())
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

        self.patchify = kind == "small"  # stride == kernel: the first conv is a matmul over disjoint patches
        self.kernels = "eager"
        """``reference``: the plain Conv2d stack on NCHW frames; ``eager``: the small encoder's first conv as a
        patch matmul, the medium and large CNNs channels-last on the CPU; ``compiled``: also, large CPU
        training batches gather patches with :func:`.kernels.edge.patches` and run the object MLP through
        :func:`.kernels.mlp.mlp_tail`."""

    def extract(self, obs: torch.Tensor) -> torch.Tensor:
        """Slot maps [B, K, h, w] of float obs in [0, 1] or uint8 obs in [0, 255]. The small encoder's first conv
        runs as a patch matmul (same maths as the Conv2d, but its backward is a plain matmul rather than a slow
        strided-conv kernel); uint8 patches are gathered as bytes and the 1/255 goes into the weight. On the
        CPU the medium and large CNNs run channels-last (NHWC), the layout oneDNN's convolutions are fastest
        in: the frames are converted once, every Conv, BatchNorm and activation keeps the layout, and the
        maps are made contiguous again when the object MLP flattens them (Cubes encoder, forward and backward
        at batch 256, fp32, 2 cores: 1.3-1.6x)."""
        if self.kernels == "reference" or not self.patchify:
            nhwc = self.kernels != "reference" and obs.device.type == "cpu"
            layout = torch.channels_last if nhwc else torch.contiguous_format
            if obs.dtype == torch.uint8:
                obs = obs.to(torch.float32, memory_format=layout).div_(255.0)   # [B, C, H, W], one copy
            elif nhwc:
                obs = obs.contiguous(memory_format=layout)
            B, _, H, W = obs.shape
            if self.training and kernels.use_compiled(self.kernels, obs, B * H * W, kernels.MIN_BN_ROWS):
                return self.fused_cnn(obs)                     # [B, K, h, w]
            return self.cnn(obs)                                # [B, K, h, w]
        conv = self.cnn[0]
        B, C, H, W = obs.shape
        k = conv.kernel_size[0]
        dtype = compute_dtype(obs, conv.weight.dtype)
        if kernels.use_compiled(self.kernels, obs, B, kernels.MIN_PATCH_BATCH):
            patches = edge.patches(obs, k, dtype)               # [B, h, w, C*k*k]
        else:
            patches = obs.reshape(B, C, H // k, k, W // k, k).permute(0, 2, 4, 1, 3, 5)   # [B, h, w, C, k, k]
            if torch.is_autocast_enabled(obs.device.type) or obs.dtype == torch.uint8:   # gather and cast in one copy
                patches = patches.to(dtype, memory_format=torch.contiguous_format)
            patches = patches.reshape(B, H // k, W // k, C * k * k)
        weight = conv.weight.flatten(1)                         # [32, C*k*k]
        if obs.dtype == torch.uint8:
            weight = weight / 255.0
        x = F.linear(patches, weight, conv.bias)                # [B, h, w, 32]
        return self.cnn[1:](x.permute(0, 3, 1, 2))              # [B, K, h, w]

    def fused_cnn(self, x: torch.Tensor) -> torch.Tensor:
        """The CNN with each (BatchNorm, ReLU / LeakyReLU) pair as one fused training-mode pair."""
        layers = list(self.cnn)
        i = 0
        while i < len(layers):
            layer = layers[i]
            slope = batchnorm.fusable_slope(layer, layers[i + 1]) if i + 1 < len(layers) else None
            if slope is not None:
                x = batchnorm.batchnorm_act(x, layer, slope)    # [B, C, H, W] channels-last
                i += 2
            else:
                x = layer(x)
                i += 1
        return x

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        maps = self.extract(obs)                                # [B, K, h, w]
        pre = self.mlp[0](maps.flatten(2))                      # [B, K, H]
        return kmlp.mlp_tail(self.mlp, pre, self.kernels)       # [B, K, D] fp32
