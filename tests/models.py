"""Model files for the server's tests: a tiny model, another architecture than the shipped one."""

from __future__ import annotations

from pathlib import Path

import torch

from rowdetr.checkpoint import save_checkpoint
from rowdetr.model import build_model, tiny_config


def tiny_checkpoint(folder: Path, seed: int) -> Path:
    """A tiny model with seeded random weights, saved as `folder`/tiny.pt (a new seed: a new model_version)."""
    torch.manual_seed(seed)
    path = folder / "tiny.pt"
    save_checkpoint(path, build_model(tiny_config()), tiny_config(), "tiny")
    return path
