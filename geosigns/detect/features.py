"""The feature network CNN^F (paper §III-A, §III-D): an All-CNN-style net whose relu3 maps are patch features.

Springenberg et al.'s All-CNN replaces pooling by strided convolution; here the three blocks have 32 / 64 /
128 filters as in the paper. Every layer uses valid (no) padding and the two 2×2 stride-2 convolutions are
the only down-sampling, so the receptive field of one relu3 output is exactly one 32×32 patch and the net
runs fully convolutionally: on an H×W image, relu3 output (i, j) equals the feature of the patch whose
top-left pixel is (row STRIDE_PX*i, column STRIDE_PX*j). Batch norm keeps training short; in eval mode it is
a per-channel affine map, so the equivalence holds exactly (to float rounding).

Model files are safetensors (weights) with the metadata as a JSON string in the safetensors header, so
loading never executes code.
"""

from __future__ import annotations

import errno
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file
from torch import nn

from geosigns.atomic import atomic_path
from geosigns.errors import ModelFileError

log = logging.getLogger(__name__)

PATCH_PX = 32
"""Side of the square input patch (and of the network's receptive field)."""
STRIDE_PX = 4
"""Total stride: neighbouring relu3 outputs are the features of patches STRIDE_PX pixels apart."""
FEATURE_DIM = 128
"""Channels of relu3, the length of one patch's feature vector."""
SIGN_FRACTION = 0.75
"""Side of the sign's bounding box as a fraction of the patch side: training crops centre the GTSRB ROI in
the patch with this side (24 of 32 px, a 4 px margin), so a detection window of side s stands for a tight
box of side SIGN_FRACTION * s around the window centre, matching GTSDB's tight boxes."""
MEAN_RGB = (0.5, 0.5, 0.5)
STD_RGB = (0.25, 0.25, 0.25)
"""Fixed input normalisation (per-image normalisation would break the fully convolutional equivalence)."""

FORMAT_NAME = "geosigns-feature-net"
FORMAT_VERSION = 1
DEFAULT_MODEL = "features-gtsrb43.safetensors"


@dataclass(frozen=True)
class FeatureNetInfo:
    """What a model file records besides its weights: classes it was trained on and how it was made."""

    class_ids: tuple[int, ...]
    """GTSRB class id of each classifier output, in output order."""
    metadata: dict[str, Any] = field(default_factory=dict)
    """Provenance and metrics: command, data, git revision, epochs, seed, test accuracy, ..."""


def _conv_bn(in_ch: int, out_ch: int, kernel_px: int, stride: int = 1) -> list[nn.Module]:
    return [
        nn.Conv2d(in_ch, out_ch, kernel_px, stride=stride, padding=0, bias=False),
        nn.BatchNorm2d(out_ch),
        nn.ReLU(inplace=True),
    ]


class FeatureNet(nn.Module):
    """CNN^F: relu3 features of 32×32 patches, plus a 1×1-conv classifier head used only for training.

    Spatial sizes on one patch: 32 -conv1 5×5-> 28 -2×2/2-> 14 -conv2a 3×3-> 12 -conv2b 3×3-> 10 -2×2/2-> 5
    -conv3a 3×3-> 3 -conv3b 3×3-> 1 (relu3). The 5×5 conv1 stands in for All-CNN's two 3×3 layers at full
    resolution, which would be the most expensive layers when the detector runs over 1360×800 images.
    """

    def __init__(self, n_classes: int, dropout: float = 0.3) -> None:
        super().__init__()
        self.body = nn.Sequential(
            *_conv_bn(3, 32, 5),
            *_conv_bn(32, 32, 2, stride=2),
            *_conv_bn(32, 64, 3),
            *_conv_bn(64, 64, 3),
            *_conv_bn(64, 64, 2, stride=2),
            *_conv_bn(64, 128, 3),
            *_conv_bn(128, FEATURE_DIM, 3),
        )
        self.head = nn.Sequential(nn.Dropout(dropout), nn.Conv2d(FEATURE_DIM, n_classes, 1))
        self.n_classes = n_classes

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """relu3 maps (N, 128, (H-32)//4+1, (W-32)//4+1) of preprocessed images (N, 3, H, W), H, W >= 32."""
        return self.body(x)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Class logits (N, n_classes) of 32×32 patches; on larger inputs, logit maps averaged over space."""
        return self.head(self.features(x)).mean(dim=(2, 3))


def preprocess(images_uint8_rgb: np.ndarray) -> torch.Tensor:
    """Turn uint8 RGB images (N, H, W, 3) into the network's normalised float input (N, 3, H, W)."""
    if images_uint8_rgb.dtype != np.uint8 or images_uint8_rgb.ndim != 4 or images_uint8_rgb.shape[3] != 3:
        raise ValueError(
            f"expected uint8 RGB images of shape (N, H, W, 3), got {images_uint8_rgb.dtype} "
            f"{images_uint8_rgb.shape}"
        )
    nchw = torch.from_numpy(np.ascontiguousarray(images_uint8_rgb)).permute(0, 3, 1, 2)
    return normalize(nchw.float() / 255.0)


def normalize(images_unit_nchw: torch.Tensor) -> torch.Tensor:
    """The normalisation step of :func:`preprocess` for float RGB tensors (N, 3, H, W) scaled to [0, 1]."""
    mean = torch.tensor(MEAN_RGB, device=images_unit_nchw.device).view(1, 3, 1, 1)
    std = torch.tensor(STD_RGB, device=images_unit_nchw.device).view(1, 3, 1, 1)
    return (images_unit_nchw - mean) / std


def output_size(input_px: int) -> int:
    """Length of the relu3 map along an image side of input_px pixels (0 when shorter than a patch)."""
    return max(0, (input_px - PATCH_PX) // STRIDE_PX + 1)


def save_feature_net(net: FeatureNet, info: FeatureNetInfo, path: Path) -> None:
    """Write weights and metadata to a safetensors file (written beside the target, then renamed)."""
    if len(info.class_ids) != net.n_classes:
        raise ValueError(f"{len(info.class_ids)} class ids for a net with {net.n_classes} outputs")
    header = {
        "format": FORMAT_NAME,
        "format_version": str(FORMAT_VERSION),
        "info": json.dumps(asdict(info), sort_keys=True),
    }
    tensors = {name: t.detach().cpu().contiguous() for name, t in net.state_dict().items()}
    write_safetensors(path, tensors, header)


def default_model_path() -> Path:
    """The 43-class GTSRB feature network shipped inside the package."""
    return Path(str(resources.files("geosigns") / "data" / "models" / DEFAULT_MODEL))


def read_safetensors(
    path: Path, message: Callable[[Exception], str]
) -> tuple[dict[str, str], dict[str, torch.Tensor]]:
    """The JSON header and tensors of a safetensors file, without executing anything it holds;
    ModelFileError(message(exc)) when the file is not one."""
    try:
        with safe_open(str(path), framework="pt") as handle:
            header = handle.metadata() or {}
            # copies, not views of the mapped file: a file replaced in place later must not change a
            # model already loaded (the forest's arrays are read lazily, when the network is built)
            tensors = {name: handle.get_tensor(name).clone() for name in handle.keys()}  # noqa: SIM118
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelFileError(message(exc)) from exc
    return header, tensors


def load_feature_net(path: Path | None = None) -> tuple[FeatureNet, FeatureNetInfo]:
    """Read a feature network (None: the shipped default) in eval mode; ModelFileError if it is not one."""
    path = default_model_path() if path is None else path
    if not path.is_file():
        raise ModelFileError(f"feature model {path} does not exist; train one with `geosigns train features`")
    header, tensors = read_safetensors(
        path, lambda exc: f"{path} is not a safetensors model file ({exc}); pass a geosigns feature model"
    )
    if header.get("format") != FORMAT_NAME:
        raise ModelFileError(f"{path} is a safetensors file but not a geosigns feature network")
    if header.get("format_version") != str(FORMAT_VERSION):
        raise ModelFileError(
            f"{path} has feature-net format version {header.get('format_version')}, this geosigns reads "
            f"{FORMAT_VERSION}; retrain with `geosigns train features`"
        )
    try:
        raw = json.loads(header["info"])
        info = FeatureNetInfo(class_ids=tuple(int(c) for c in raw["class_ids"]), metadata=raw["metadata"])
        net = FeatureNet(n_classes=len(info.class_ids))
        net.load_state_dict(tensors, strict=True)
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise ModelFileError(f"{path} is a damaged geosigns feature network ({exc}); retrain it") from exc
    net.eval()
    return net, info


def write_safetensors(path: Path, tensors: dict[str, torch.Tensor], header: dict[str, str]) -> None:
    """One safetensors file written atomically; a failed write (a full disk: safetensors raises its own
    error, not an OSError) is an OSError naming the file, and leaves nothing behind."""
    with atomic_path(path) as tmp:
        try:
            save_file(tensors, str(tmp), metadata=header)
        except SafetensorError as exc:
            raise OSError(
                errno.EIO, str(exc).splitlines()[0] if str(exc) else "write failed", str(path)
            ) from exc
