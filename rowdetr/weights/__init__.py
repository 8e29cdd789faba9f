"""Model files shipped with the package: the demo checkpoint is the default model everywhere."""

from __future__ import annotations

from pathlib import Path

DEMO_CHECKPOINT = Path(__file__).with_name("demo.pt")


def default_checkpoint() -> Path:
    """The shipped demo model; a clear error if this install lacks it."""
    if not DEMO_CHECKPOINT.is_file():
        raise FileNotFoundError(f"the demo checkpoint {DEMO_CHECKPOINT} is missing from this install")
    return DEMO_CHECKPOINT
