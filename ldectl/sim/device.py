"""Where tensors live: the one rule that turns ``--device auto|cpu|cuda`` into a torch device."""

from __future__ import annotations

import torch

from ldectl.errors import UsageError


def resolve_device(device: str | torch.device) -> torch.device:
    """``auto`` picks CUDA when it is available; anything else is passed to torch.

    Raises:
        UsageError: CUDA asked for but absent, or not a torch device name.
    """
    if isinstance(device, torch.device):
        return device
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"device '{device}'", "CUDA is not available on this machine", "use --device cpu or auto")
    try:
        return torch.device(device)
    except RuntimeError:
        raise UsageError(f"device '{device}'", "not a torch device", "use auto, cpu or cuda") from None
