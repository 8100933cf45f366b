"""Where the detector runs: ``auto`` picks CUDA when torch sees a GPU, else the CPU."""

from __future__ import annotations

import torch

from geosigns.errors import GeosignsError

DEVICE_CHOICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> torch.device:
    """The torch device for ``auto``/``cpu``/``cuda`` (``cuda:N`` too); a clear error without a GPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cpu":
        return torch.device("cpu")
    if name == "cuda" or name.startswith("cuda:"):
        if not torch.cuda.is_available():
            raise GeosignsError(
                f"--device {name}: torch sees no CUDA GPU here (CPU-only build or no driver); "
                "use --device cpu or auto"
            )
        return torch.device(name)
    raise GeosignsError(f"--device must be one of {', '.join(DEVICE_CHOICES)}, not {name!r}")
