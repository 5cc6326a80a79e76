"""Torch reference networks for the parity tests, written from the layouts in
`docs/frankmocap-conventions.md` (§1, §3); nothing here is FrankMocap or SPIN code.

torchvision is not installed, so `ResNet50Trunk` re-creates torchvision's `resnet50` trunk (v1.5
Bottleneck, stride on the 3x3 conv, no `fc`) with torchvision's attribute names, hence its
`state_dict()` keys. `HandNet` has the released hand checkpoint's key layout (`main_encoder.*` with
`main_encoder.fc1`, `feat_encoder.1`, `regressor.0`), `HMR` SPIN's (`conv1` ... `layer4`, `fc1`,
`fc2`, `decpose`, `decshape`, `deccam`, buffers `init_pose/init_shape/init_cam`).
`randomise` gives random conv / linear weights and random BN affine parameters and running
statistics, so that every part of the conversion matters.
"""

from __future__ import annotations

import torch
from torch import nn


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, inplanes, planes, stride=1, downsample=None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU()
        self.downsample = downsample

    def forward(self, x):
        shortcut = x if self.downsample is None else self.downsample(x)
        y = self.relu(self.bn1(self.conv1(x)))
        y = self.relu(self.bn2(self.conv2(y)))
        return self.relu(self.bn3(self.conv3(y)) + shortcut)


class ResNet50Trunk(nn.Module):
    """torchvision names; `trunk(x)` -> the NCHW layer4 map."""

    def __init__(self):
        super().__init__()
        self._inplanes = 64
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU()
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = self._make_layer(64, 3, 1)
        self.layer2 = self._make_layer(128, 4, 2)
        self.layer3 = self._make_layer(256, 6, 2)
        self.layer4 = self._make_layer(512, 3, 2)

    def _make_layer(self, planes, blocks, stride):
        down = None
        if stride != 1 or self._inplanes != planes * 4:
            down = nn.Sequential(nn.Conv2d(self._inplanes, planes * 4, 1, stride=stride, bias=False),
                                 nn.BatchNorm2d(planes * 4))
        layers = [Bottleneck(self._inplanes, planes, stride, down)]
        self._inplanes = planes * 4
        layers += [Bottleneck(self._inplanes, planes) for _ in range(1, blocks)]
        return nn.Sequential(*layers)

    def trunk(self, x):
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))

    def forward(self, x):
        return self.trunk(x)


class HandEncoder(ResNet50Trunk):
    """The hand module's `main_encoder`: trunk -> AvgPool2d(7) -> flatten -> relu -> fc1 -> relu."""

    def __init__(self):
        super().__init__()
        self.avgpool = nn.AvgPool2d(7)
        self.fc1 = nn.Linear(2048, 1024)

    def forward(self, x):
        x = self.avgpool(self.trunk(x)).flatten(1)
        return self.relu(self.fc1(self.relu(x)))


class HandNet(nn.Module):
    """The released hand network's layout; `mean_params` is a plain attribute (not in the state_dict)."""

    def __init__(self, mean_params: torch.Tensor):
        super().__init__()
        self.main_encoder = HandEncoder()
        self.feat_encoder = nn.Sequential(nn.ReLU(), nn.Linear(1024, 1024), nn.ReLU())
        self.regressor = nn.Sequential(nn.Linear(1024 + 61, 61))
        self.mean_params = mean_params.reshape(1, 61).float()

    def forward(self, x):
        feat = self.feat_encoder(self.main_encoder(x))
        p = self.mean_params.expand(x.shape[0], 61)
        for _ in range(3):
            p = p + self.regressor(torch.cat([feat, p], 1))
        return p


def rot6d_to_rotmat(x):
    """SPIN's 6D -> matrix: view (-1, 3, 2), Gram-Schmidt on the columns, columns stacked."""
    x = x.reshape(-1, 3, 2)
    a1, a2 = x[:, :, 0], x[:, :, 1]
    b1 = nn.functional.normalize(a1)
    b2 = nn.functional.normalize(a2 - torch.einsum("bi,bi->b", b1, a2).unsqueeze(-1) * b1)
    b3 = torch.cross(b1, b2, dim=1)
    return torch.stack((b1, b2, b3), dim=-1)


class HMR(ResNet50Trunk):
    """SPIN's HMR layout: trunk at the top level, 3 IEF iterations without ReLU."""

    def __init__(self, init_pose, init_shape, init_cam):
        super().__init__()
        self.avgpool = nn.AvgPool2d(7)
        self.fc1 = nn.Linear(2048 + 144 + 10 + 3, 1024)
        self.drop1 = nn.Dropout()
        self.fc2 = nn.Linear(1024, 1024)
        self.drop2 = nn.Dropout()
        self.decpose = nn.Linear(1024, 144)
        self.decshape = nn.Linear(1024, 10)
        self.deccam = nn.Linear(1024, 3)
        self.register_buffer("init_pose", init_pose.reshape(1, 144).float())
        self.register_buffer("init_shape", init_shape.reshape(1, 10).float())
        self.register_buffer("init_cam", init_cam.reshape(1, 3).float())

    def forward(self, x):
        b = x.shape[0]
        xf = self.avgpool(self.trunk(x)).flatten(1)
        pose = self.init_pose.expand(b, -1)
        shape = self.init_shape.expand(b, -1)
        cam = self.init_cam.expand(b, -1)
        for _ in range(3):
            xc = torch.cat([xf, pose, shape, cam], 1)
            xc = self.drop2(self.fc2(self.drop1(self.fc1(xc))))
            pose = self.decpose(xc) + pose
            shape = self.decshape(xc) + shape
            cam = self.deccam(xc) + cam
        return rot6d_to_rotmat(pose).reshape(b, 24, 3, 3), shape, cam


def randomise(model: nn.Module, seed: int, linear_scale: float = 1.0) -> nn.Module:
    """Random conv / linear weights (fan-in scaled), random BN affine and running stats; eval mode."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                fan_in = m.weight[0].numel()
                m.weight.copy_(torch.randn(m.weight.shape, generator=g) * (2.0 / fan_in) ** 0.5)
                if isinstance(m, nn.Linear):
                    m.weight.mul_(linear_scale)
                    m.bias.copy_(0.1 * torch.randn(m.bias.shape, generator=g))
            elif isinstance(m, nn.BatchNorm2d):
                c = m.num_features
                m.weight.copy_(0.5 + torch.rand(c, generator=g))
                m.bias.copy_(0.2 * torch.randn(c, generator=g))
                m.running_mean.copy_(0.2 * torch.randn(c, generator=g))
                m.running_var.copy_(0.5 + torch.rand(c, generator=g))
    return model.eval()


def numpy_state_dict(model: nn.Module) -> dict:
    return {k: v.detach().cpu().numpy().copy() for k, v in model.state_dict().items()}
