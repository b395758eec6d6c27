"""PipeNet: a small single-stage anchor-free detector (about 1 M parameters).

Backbone of strided 3x3 conv-BN-ReLU stages with residual bottleneck blocks (strides 2..32),
a top-down feature pyramid (1x1 laterals, nearest upsampling, addition, 3x3 smoothing) and a
head shared over the levels 8, 16 and 32 that emits per cell ``(tx, ty, tw, th, to, tc..)``:
the raw values of the "usm-anchor-free-v1" contract (:mod:`..onnx_detector`). ReLU keeps the
graph simple for onnxruntime fusions and int8 quantisation.
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["PipeNet", "STRIDES"]

STRIDES = (8, 16, 32)


def _cbr(c_in: int, c_out: int, k: int = 3, s: int = 1) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, s, k // 2, bias=False), nn.BatchNorm2d(c_out),
                         nn.ReLU(inplace=True))


class _Bottleneck(nn.Module):
    def __init__(self, c: int) -> None:
        super().__init__()
        self.body = nn.Sequential(_cbr(c, c // 2, 1), _cbr(c // 2, c, 3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class PipeNet(nn.Module):
    """Input (B, 3, H, W) RGB in [0, 1]; output (B, A, 5 + n_classes), levels 8, 16, 32."""

    def __init__(self, n_classes: int = 3, width: tuple[int, ...] = (16, 32, 64, 128, 192),
                 neck: int = 64) -> None:
        super().__init__()
        w = width
        self.n_classes = n_classes
        self.stem = nn.Sequential(_cbr(3, w[0], 3, 2), _cbr(w[0], w[1], 3, 2), _Bottleneck(w[1]))
        self.s8 = nn.Sequential(_cbr(w[1], w[2], 3, 2), _Bottleneck(w[2]))
        self.s16 = nn.Sequential(_cbr(w[2], w[3], 3, 2), _Bottleneck(w[3]))
        self.s32 = nn.Sequential(_cbr(w[3], w[4], 3, 2), _Bottleneck(w[4]))
        self.lat = nn.ModuleList([nn.Conv2d(c, neck, 1) for c in (w[2], w[3], w[4])])
        self.smooth = nn.ModuleList([_cbr(neck, neck, 3) for _ in range(3)])
        self.head_stem = _cbr(neck, neck, 3)
        self.head_out = nn.Conv2d(neck, 5 + n_classes, 1)
        with torch.no_grad():  # start with low objectness (prior 0.01) and unit boxes
            self.head_out.bias.zero_()
            self.head_out.bias[4] = -4.6
            self.head_out.bias[5:] = -2.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c2 = self.stem(x)
        c3 = self.s8(c2)
        c4 = self.s16(c3)
        c5 = self.s32(c4)
        p5 = self.lat[2](c5)
        p4 = self.lat[1](c4) + nn.functional.interpolate(p5, scale_factor=2.0, mode="nearest")
        p3 = self.lat[0](c3) + nn.functional.interpolate(p4, scale_factor=2.0, mode="nearest")
        outs = []
        for p, sm in zip((p3, p4, p5), self.smooth, strict=True):
            y = self.head_out(self.head_stem(sm(p)))
            outs.append(y.flatten(2).transpose(1, 2))  # (B, h*w, 5 + C), row-major cells
        return torch.cat(outs, dim=1)
