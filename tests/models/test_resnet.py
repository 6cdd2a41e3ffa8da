"""The project's ResNet-18: stage shapes and loading torchvision-format state dicts."""
from __future__ import annotations

import pytest
import torch

from hoi_core.errors import InputError
from hoi_core.models.resnet import ResNet18, load_torchvision_file, load_torchvision_state_dict, torchvision_key


def torchvision_resnet18_shapes() -> dict:
    """The parameter/buffer names and shapes of torchvision's resnet18, written out independently."""
    shapes = {"conv1.weight": (64, 3, 7, 7)}

    def bn(prefix, c):
        shapes.update({f"{prefix}.weight": (c,), f"{prefix}.bias": (c,), f"{prefix}.running_mean": (c,),
                       f"{prefix}.running_var": (c,), f"{prefix}.num_batches_tracked": ()})

    bn("bn1", 64)
    cin = 64
    for layer, c in zip((1, 2, 3, 4), (64, 128, 256, 512)):
        for b in (0, 1):
            p = f"layer{layer}.{b}"
            shapes[f"{p}.conv1.weight"] = (c, cin if b == 0 else c, 3, 3)
            bn(f"{p}.bn1", c)
            shapes[f"{p}.conv2.weight"] = (c, c, 3, 3)
            bn(f"{p}.bn2", c)
            if b == 0 and layer > 1:
                shapes[f"{p}.downsample.0.weight"] = (c, cin, 1, 1)
                bn(f"{p}.downsample.1", c)
        cin = c
    shapes["fc.weight"] = (1000, 512)
    shapes["fc.bias"] = (1000,)
    return shapes


def test_stage_shapes():
    m = ResNet18(width=16).eval()
    feats = m(torch.rand(2, 3, 64, 96))
    assert [tuple(f.shape) for f in feats] == [(2, 16, 16, 24), (2, 32, 8, 12), (2, 64, 4, 6), (2, 128, 2, 3)]


def test_key_map_examples():
    assert torchvision_key("stem.conv.weight") == "conv1.weight"
    assert torchvision_key("stem.bn.running_var") == "bn1.running_var"
    assert torchvision_key("stages.1.0.down.conv.weight") == "layer2.0.downsample.0.weight"
    assert torchvision_key("stages.3.0.down.bn.bias") == "layer4.0.downsample.1.bias"
    assert torchvision_key("stages.2.1.bn2.weight") == "layer3.1.bn2.weight"


def test_loads_torchvision_format_state_dict(tmp_path):
    torch.manual_seed(0)
    shapes = torchvision_resnet18_shapes()
    assert len(shapes) == 122  # torchvision resnet18().state_dict() has 122 entries
    tv = {}
    for k, s in shapes.items():
        if k.endswith("num_batches_tracked"):
            tv[k] = torch.tensor(7)
        elif k.endswith("running_var"):
            tv[k] = torch.rand(s) + 0.5
        else:
            tv[k] = torch.randn(s) * 0.1
    m = ResNet18(width=64)
    ours = m.state_dict()
    assert len(ours) == 120  # everything but fc
    ignored = load_torchvision_state_dict(m, tv)
    assert ignored == ["fc.bias", "fc.weight"]
    sd = m.state_dict()
    assert torch.equal(sd["stem.conv.weight"], tv["conv1.weight"])
    assert torch.equal(sd["stages.2.0.down.conv.weight"], tv["layer3.0.downsample.0.weight"])
    assert torch.equal(sd["stages.3.1.bn2.running_mean"], tv["layer4.1.bn2.running_mean"])
    for k in sd:
        assert torch.equal(sd[k], tv[torchvision_key(k)]), k
    # the same through a .safetensors file
    from safetensors.torch import save_file
    f = tmp_path / "resnet18.safetensors"
    save_file(tv, str(f))
    m2 = ResNet18(width=64)
    load_torchvision_file(m2, f)
    x = torch.rand(1, 3, 64, 64)
    m.eval(), m2.eval()
    with torch.no_grad():
        assert torch.allclose(m(x)[-1], m2(x)[-1])


def test_torchvision_errors(tmp_path):
    tv = {k: torch.zeros(s) for k, s in torchvision_resnet18_shapes().items()}
    with pytest.raises(InputError, match="need resnet_width 64"):
        load_torchvision_state_dict(ResNet18(width=32), tv)
    broken = dict(tv)
    del broken["layer2.0.downsample.0.weight"]
    with pytest.raises(InputError, match="missing torchvision key 'layer2.0.downsample.0.weight'"):
        load_torchvision_state_dict(ResNet18(width=64), broken)
    extra = dict(tv, **{"layer5.0.conv1.weight": torch.zeros(1)})
    with pytest.raises(InputError, match="unexpected keys"):
        load_torchvision_state_dict(ResNet18(width=64), extra)
    p = tmp_path / "weights.pth"
    p.write_bytes(b"x")
    with pytest.raises(InputError, match="pickled .pth"):
        load_torchvision_file(ResNet18(), p)
