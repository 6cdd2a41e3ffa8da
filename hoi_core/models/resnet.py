"""ResNet-18 (He et al. 2016), the project's own implementation (torchvision does not import beside the
CPU torch here). It returns the feature maps of its four stages for pixel-aligned sampling.

``width`` is the base channel count (64 in the standard network, stages 64/128/256/512). At width 64
the network has exactly torchvision's ``resnet18`` layout, and :func:`load_torchvision_state_dict`
loads a torchvision-format state dict (e.g. ImageNet weights a user has on disk) through an explicit
key map; the classifier ``fc.*`` is ignored. Our own parameter names differ on purpose (``stem.*``,
``stages.S.B.*``) so that the mapping is written down in one place: :func:`torchvision_key`.
"""
from __future__ import annotations

import re

import torch
import torch.nn as nn

from hoi_core.errors import InputError

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.relu = nn.ReLU(inplace=True)
        self.down = None
        if stride != 1 or cin != cout:
            self.down = nn.Sequential()
            self.down.add_module("conv", nn.Conv2d(cin, cout, 1, stride, bias=False))
            self.down.add_module("bn", nn.BatchNorm2d(cout))

    def forward(self, x):
        idt = x if self.down is None else self.down(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return self.relu(y + idt)


class ResNet18(nn.Module):
    """Stages at strides 4, 8, 16, 32 with widths w, 2w, 4w, 8w. ``forward`` → list of 4 maps."""

    def __init__(self, width: int = 64):
        super().__init__()
        self.width = width
        self.stem = nn.Sequential()
        self.stem.add_module("conv", nn.Conv2d(3, width, 7, 2, 3, bias=False))
        self.stem.add_module("bn", nn.BatchNorm2d(width))
        self.stem.add_module("relu", nn.ReLU(inplace=True))
        self.stem.add_module("pool", nn.MaxPool2d(3, 2, 1))
        chans = [width, 2 * width, 4 * width, 8 * width]
        self.channels = chans
        stages = []
        cin = width
        for s, c in enumerate(chans):
            stride = 1 if s == 0 else 2
            stages.append(nn.Sequential(BasicBlock(cin, c, stride), BasicBlock(c, c, 1)))
            cin = c
        self.stages = nn.ModuleList(stages)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        for st in self.stages:  # zero-init the last BN of each block: stabler from-scratch training
            for b in st:
                nn.init.zeros_(b.bn2.weight)

    def forward(self, x: torch.Tensor, upto: int = 4) -> list[torch.Tensor]:
        x = self.stem(x)
        feats = []
        for s in range(upto):
            x = self.stages[s](x)
            feats.append(x)
        return feats


def torchvision_key(our_key: str) -> str:
    """Our parameter name → torchvision resnet18's (``stages.1.0.down.conv.weight`` →
    ``layer2.0.downsample.0.weight``)."""
    m = re.match(r"^stem\.conv\.(.*)$", our_key)
    if m:
        return f"conv1.{m.group(1)}"
    m = re.match(r"^stem\.bn\.(.*)$", our_key)
    if m:
        return f"bn1.{m.group(1)}"
    m = re.match(r"^stages\.(\d)\.(\d)\.down\.(conv|bn)\.(.*)$", our_key)
    if m:
        j = "0" if m.group(3) == "conv" else "1"
        return f"layer{int(m.group(1)) + 1}.{m.group(2)}.downsample.{j}.{m.group(4)}"
    m = re.match(r"^stages\.(\d)\.(\d)\.(conv1|conv2|bn1|bn2)\.(.*)$", our_key)
    if m:
        return f"layer{int(m.group(1)) + 1}.{m.group(2)}.{m.group(3)}.{m.group(4)}"
    raise KeyError(our_key)


def load_torchvision_state_dict(model: ResNet18, state: dict, where: str = "state dict") -> list[str]:
    """Load a torchvision-format resnet18 state dict into ``model``; returns the ignored keys (fc.*).

    Raises InputError naming the first missing key or shape mismatch (e.g. a width other than 64)."""
    ours = model.state_dict()
    new = {}
    for k, v in ours.items():
        tk = torchvision_key(k)
        if tk not in state:
            raise InputError(f"{where}: missing torchvision key {tk!r} (for {k!r}); not a resnet18 state dict?")
        t = state[tk]
        if tuple(t.shape) != tuple(v.shape):
            raise InputError(
                f"{where}: {tk!r} has shape {tuple(t.shape)}, the model expects {tuple(v.shape)} "
                f"(torchvision weights need resnet_width 64, this model has {model.width})")
        new[k] = t
    used = {torchvision_key(k) for k in ours}
    ignored = sorted(k for k in state if k not in used)
    unexpected = [k for k in ignored if not k.startswith("fc.")]
    if unexpected:
        raise InputError(f"{where}: unexpected keys for resnet18: {unexpected[:5]}")
    model.load_state_dict(new, strict=True)
    return ignored


def load_torchvision_file(model: ResNet18, path) -> list[str]:
    """Load torchvision resnet18 weights from a .safetensors file (``.pth`` files are pickles and are
    refused: convert them with ``safetensors.torch.save_file(torch.load(p, weights_only=True), out)``)."""
    from pathlib import Path
    path = Path(path)
    if path.suffix != ".safetensors":
        raise InputError(f"{path}: give backbone weights as .safetensors (pickled .pth files are not loaded)")
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    from safetensors.torch import load_file
    try:
        state = load_file(str(path))
    except Exception as e:
        raise InputError(f"{path}: unreadable safetensors ({e})") from None
    return load_torchvision_state_dict(model, state, where=str(path))
