"""ResNet-18 basic blocks and the fused backbone (paper IV, Fig. 5).

The image branch is ResNet-18 (He et al. 2016) built from pre-activation basic blocks
(He et al. 2016, "Identity mappings", the paper's [he2016identity]): a 7x7 stride-2 stem
with max-pool, then four stages of two blocks (64, 128, 256, 512 channels, strides 1, 2, 2,
2), then extra stride-2 blocks for SSD's coarser maps. The radar branch has its own stem
(7x7 stride 2) and one stride-2 basic block. The first block after each stem uses the stem's
BN-ReLU as its pre-activation (``input_activated``):

* ``concat``: stem, max-pool, block -> stride 8, concatenated with the output of the second
  image stage (stride 8) and fed to the third stage;
* ``add``: stem without the max-pool, block -> stride 4, added element-wise to the output of
  the first image stage (stride 4, 64 channels);
* ``none``: no radar branch.

The feature maps handed to the heads are the (fused) stride-8 map, the third and fourth
stages and the extra blocks, each through BN + ReLU (pre-activation blocks leave their
output un-normalised).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _conv3x3(c_in: int, c_out: int, stride: int = 1) -> nn.Conv2d:
    return nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)


class BasicBlock(nn.Module):
    """Pre-activation basic block: BN-ReLU-conv3x3-BN-ReLU-conv3x3 plus the shortcut.

    (B, c_in, H, W) -> (B, c_out, ceil(H / stride), ceil(W / stride)); the shortcut is a
    1x1 strided conv of the pre-activated input when the shape changes.

    ``input_activated``: the input already went through BN-ReLU (a block right after a stem),
    so the block's own pre-activation is left out and the shortcut takes the input as it is.
    This is how the reference pre-activation ResNet treats the first block after the stem
    (fb.resnet.torch, ``preresnet.lua``, "both_preact"); normalising the stem's output twice
    would cost a BN-ReLU over the largest map of the network for nothing.
    """

    def __init__(self, c_in: int, c_out: int, stride: int = 1, *, input_activated: bool = False) -> None:
        super().__init__()
        self.bn1 = None if input_activated else nn.BatchNorm2d(c_in)
        self.conv1 = _conv3x3(c_in, c_out, stride)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.conv2 = _conv3x3(c_out, c_out)
        self.shortcut = (nn.Conv2d(c_in, c_out, 1, stride=stride, bias=False)
                         if stride != 1 or c_in != c_out else None)

    def forward(self, x: Tensor) -> Tensor:
        out = x if self.bn1 is None else torch.relu(self.bn1(x))
        skip = self.shortcut(out) if self.shortcut is not None else x
        out = self.conv1(out)
        out = self.conv2(torch.relu(self.bn2(out)))
        return out + skip


def make_stage(c_in: int, c_out: int, blocks: int, stride: int, *, input_activated: bool = False,
               ) -> nn.Sequential:
    """``blocks`` basic blocks, the first with ``stride`` (and ``input_activated``, see :class:`BasicBlock`)."""
    layers = [BasicBlock(c_in, c_out, stride, input_activated=input_activated)]
    layers += [BasicBlock(c_out, c_out) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class Stem(nn.Sequential):
    """7x7 stride-2 conv, BN, ReLU, and (optionally) a 3x3 stride-2 max-pool (ResNet's stem)."""

    def __init__(self, c_in: int, c_out: int, *, max_pool: bool) -> None:
        layers: list[nn.Module] = [nn.Conv2d(c_in, c_out, 7, stride=2, padding=3, bias=False),
                                   nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
        if max_pool:
            layers.append(nn.MaxPool2d(3, stride=2, padding=1))
        super().__init__(*layers)


class RadarBranch(nn.Sequential):
    """The radar branch (paper IV): own stem, max-pool for ``concat`` (none for ``add``), one stride-2 block.

    (B, 2, H, W) -> (B, channels, H / 8, W / 8) with the max-pool, (B, channels, H / 4, W / 4) without.
    """

    def __init__(self, c_in: int, channels: int, *, max_pool: bool) -> None:
        super().__init__(Stem(c_in, channels, max_pool=max_pool),
                         BasicBlock(channels, channels, stride=2, input_activated=True))


class FusionBackbone(nn.Module):
    """ResNet-18 image branch, optional radar branch (``fusion``), extra blocks; returns the multi-scale maps.

    ``forward(rgb (B, 3, H, W), radar (B, 2, H, W) or None) -> list of (B, C_k, H_k, W_k)``,
    strides 8, 16, 32, 64, ... with ``out_channels[k]`` = C_k. Inputs are normalised floats.
    """

    def __init__(self, fusion: str, *, radar_channels: int = 64, extra_channels: tuple[int, ...] = (256, 256),
                 rgb_channels: int = 3, radar_in_channels: int = 2) -> None:
        super().__init__()
        if fusion not in ("none", "concat", "add"):
            raise ValueError(f"fusion: must be none, concat or add, got {fusion!r}")
        self.fusion = fusion
        self.stem = Stem(rgb_channels, 64, max_pool=True)
        self.layer1 = make_stage(64, 64, 2, 1, input_activated=True)
        self.layer2 = make_stage(64, 128, 2, 2)
        c8 = 128
        self.radar: RadarBranch | None = None
        if fusion == "concat":
            self.radar = RadarBranch(radar_in_channels, radar_channels, max_pool=True)
            c8 = 128 + radar_channels
        elif fusion == "add":
            if radar_channels != 64:
                raise ValueError("radar_channels: must be 64 for fusion 'add'")
            self.radar = RadarBranch(radar_in_channels, radar_channels, max_pool=False)
        self.layer3 = make_stage(c8, 256, 2, 2)
        self.layer4 = make_stage(256, 512, 2, 2)
        extras = []
        c = 512
        for c_out in extra_channels:
            extras.append(BasicBlock(c, c_out, stride=2))
            c = c_out
        self.extras = nn.ModuleList(extras)
        self.out_channels: list[int] = [c8, 256, 512, *extra_channels]
        self.out_norms = nn.ModuleList(
            nn.Sequential(nn.BatchNorm2d(ch), nn.ReLU(inplace=True)) for ch in self.out_channels)

    def forward(self, rgb: Tensor, radar: Tensor | None = None) -> list[Tensor]:
        if (self.radar is None) != (radar is None):
            raise ValueError(f"radar: fusion {self.fusion!r} {'needs' if self.radar is not None else 'takes no'} "
                             "radar input")
        x = self.layer1(self.stem(rgb))
        if self.fusion == "add":
            x = x + self.radar(radar)
        x = self.layer2(x)
        if self.fusion == "concat":
            x = torch.cat([x, self.radar(radar)], dim=1)
        maps = [x]
        x = self.layer3(x)
        maps.append(x)
        x = self.layer4(x)
        maps.append(x)
        for block in self.extras:
            x = block(x)
            maps.append(x)
        return [norm(m) for norm, m in zip(self.out_norms, maps, strict=True)]
