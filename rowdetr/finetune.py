"""What a fine-tune adds to training: frozen parts, a synthetic mix, a held-out split, a new input size,
checked settings.

Fine-tuning a shipped model on a few tens of labeled photos risks two things: the new images pull
the whole network towards themselves and it forgets the fields it knew, and there are too few images
to set some aside by hand. So a fine-tune can hold the backbone (or everything but the output heads)
fixed for its first epochs, mix a fresh batch of synthetic images of a known preset into every
epoch, and hold out a seeded share of the labeled images to pick the best checkpoint by. And it can
train the model at another input size: a model trained small sees a large photo's plants at a fraction
of their pixels, and none of its weights depends on the size.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from rowdetr.data.augment import AugmentConfig
from rowdetr.data.dataset import RowDataset, SampleRecord
from rowdetr.data.synthetic import PRESETS, generate
from rowdetr.model import RowDetrConfig
from rowdetr.model.config import check_image_size

if TYPE_CHECKING:
    from rowdetr.train import TrainConfig

FREEZE_PARTS = ("backbone", "all-but-heads")
# The layers that turn features into scores and curves; "all-but-heads" trains only these.
HEAD_MODULES = ("query_selection.score_head", "query_selection.poly_head", "decoder.curve_heads",
                "decoder.score_heads")
# `heldout` exists to score a model on a field unlike its training data: training on it would void that.
EVALUATION_ONLY_PRESETS = ("heldout",)
# Mixed-in images draw their generator seeds from here up, above every seed the documented training,
# validation and evaluation sets use, so a mix never repeats an image a model is scored on.
MIX_SEED_FLOOR = 10_000_000


class SettingError(ValueError):
    """A training setting that cannot work, found before any training starts; names the setting."""

    def __init__(self, setting: str, value: object, reason: str):
        self.setting, self.value, self.reason = setting, value, reason
        super().__init__(f"{setting} = {value!r}: {reason}")

    @property
    def option(self) -> str:
        """The command-line option that sets it."""
        return "--" + self.setting.replace("_", "-")


@dataclass(frozen=True)
class MixSpec:
    preset: str
    count: int


def trainable_presets() -> list[str]:
    return [name for name in PRESETS if name not in EVALUATION_ONLY_PRESETS]


def parse_mix(text: str | None) -> MixSpec | None:
    """"PRESET:N" as a MixSpec (None for no mix); a SettingError says what is wrong with it."""
    if text is None:
        return None
    preset, colon, count_text = text.partition(":")
    if not colon:
        raise SettingError("mix", text, "expected PRESET:N, e.g. field:32")
    choices = ", ".join(trainable_presets())
    if preset in EVALUATION_ONLY_PRESETS:
        raise SettingError("mix", text, f"preset {preset!r} is for evaluation only; choose one of {choices}")
    if preset not in PRESETS:
        raise SettingError("mix", text, f"unknown synthetic preset {preset!r}; choose one of {choices}")
    try:
        count = int(count_text)
    except ValueError:
        raise SettingError("mix", text, f"N must be a whole number of images, got {count_text!r}") from None
    if count < 1:
        raise SettingError("mix", text, "N must be at least 1")
    return MixSpec(preset, count)


def check_settings(config: TrainConfig) -> None:
    """Every fine-tuning setting on its own; the split's size is checked once the data is scanned."""
    if config.freeze is not None and config.freeze not in FREEZE_PARTS:
        raise SettingError("freeze", config.freeze, f"choose {' or '.join(FREEZE_PARTS)}")
    if config.freeze is not None and config.freeze_epochs < 1:
        raise SettingError("freeze_epochs", config.freeze_epochs,
                           f"--freeze {config.freeze} needs the number of epochs it lasts, at least 1")
    if config.freeze is None and config.freeze_epochs != 0:
        raise SettingError("freeze_epochs", config.freeze_epochs, "needs --freeze backbone or all-but-heads")
    parse_mix(config.mix)
    if config.max_minutes is not None and not config.max_minutes > 0:
        raise SettingError("max_minutes", config.max_minutes, "must be more than 0")
    if not config.val_every_minutes >= 0:
        raise SettingError("val_every_minutes", config.val_every_minutes, "must be 0 (every epoch) or more")
    if config.val_fraction is not None and not 0 < config.val_fraction < 1:
        raise SettingError("val_fraction", config.val_fraction, "must lie strictly between 0 and 1")
    if config.input_size is not None:
        size = config.input_size
        if len(size) != 2 or not all(isinstance(side, int) for side in size):
            raise SettingError("input_size", size, "give the width and the height in pixels, e.g. 448x256")
        try:
            check_image_size(*size, what="the input size")
        except ValueError as error:
            raise SettingError("input_size", f"{size[0]}x{size[1]}", str(error)) from None


def at_input_size(model_config: RowDetrConfig, size: tuple[int, int] | None, resumed: bool) -> RowDetrConfig:
    """The model's config at the input size a run asks for (None: as it is); a resumed run keeps its own."""
    current = (model_config.input_width, model_config.input_height)
    if size is None or tuple(size) == current:
        return model_config
    if resumed:
        raise SettingError("input_size", f"{size[0]}x{size[1]}",
                           f"the run being resumed trains at {current[0]}x{current[1]}; resume it at that size")
    return dataclasses.replace(model_config, input_width=size[0], input_height=size[1])


@dataclass
class PartFreeze:
    """`part` of the model holds still for the first `epochs` epochs."""

    part: str
    epochs: int

    def covers(self, name: str) -> bool:
        """Whether the parameter, buffer or module called `name` belongs to the frozen part."""
        if self.part == "backbone":
            return name == "backbone" or name.startswith("backbone.")
        return not any(name == head or name.startswith(head + ".") for head in HEAD_MODULES)

    def apply(self, model: torch.nn.Module, epoch: int) -> set[str]:
        """Freeze or release the part for `epoch` (call after `model.train()`); returns the names of the
        state entries that hold still this epoch."""
        frozen = epoch < self.epochs
        for name, param in model.named_parameters():
            if self.covers(name):
                param.requires_grad_(not frozen)
        if not frozen:
            return set()
        for name, module in model.named_modules():
            holds_a_head = any(head.startswith(name + ".") for head in HEAD_MODULES)
            if name and self.covers(name) and not holds_a_head:
                module.eval()  # batch statistics and dropout are part of what holds still
        return {name for name in model.state_dict() if self.covers(name)}


class SyntheticMix(RowDataset):
    """`count` synthetic images of a preset, new ones every epoch, the same ones for the same seed and epoch."""

    def __init__(self, spec: MixSpec, input_size: tuple[int, int], degree: int,
                 augment_config: AugmentConfig | None, seed: int):
        super().__init__([], input_size, degree, augment_config, seed)
        self.spec = spec

    def __len__(self) -> int:
        return self.spec.count

    def image_seeds(self) -> np.ndarray:
        """This epoch's generator seeds."""
        rng = np.random.default_rng((self.seed, self.epoch))
        return rng.integers(MIX_SEED_FLOOR, 2**31 - 1, size=self.spec.count)

    def load(self, index: int) -> tuple[np.ndarray, list[np.ndarray]]:
        # Rendered at twice the input size and shrunk like a photo, as the synthetic sets that trained
        # the shipped models were.
        width, height = self.input_size
        sample = generate(self.spec.preset, int(self.image_seeds()[index]), (2 * width, 2 * height))
        return sample.image, [row.copy() for row in sample.rows]


@dataclass
class ValidationSplit:
    train: list[SampleRecord]
    validation: list[SampleRecord]


def split_order(sample: SampleRecord, seed: int) -> str:
    """Each image's place in the draw depends only on its file name and the seed, so adding images to
    a folder moves few of the others across the split."""
    return hashlib.sha256(f"{seed}/{sample.image_path.name}".encode()).hexdigest()


def split_validation(samples: list[SampleRecord], fraction: float, seed: int) -> ValidationSplit:
    """Hold out round(fraction × n) of the labeled images (at least one) for validation."""
    held_count = max(1, int(fraction * len(samples) + 0.5))
    if held_count >= len(samples):
        raise SettingError("val_fraction", fraction, f"holds out {held_count} of the {len(samples)} labeled "
                                                     "images, leaving none to train on")
    drawn = sorted(samples, key=lambda sample: split_order(sample, seed))
    by_name = attrgetter("image_path.name")
    return ValidationSplit(sorted(drawn[held_count:], key=by_name), sorted(drawn[:held_count], key=by_name))


def write_split(path: Path, split: ValidationSplit, fraction: float, seed: int) -> None:
    """The split as file names, so a run can be repeated and its validation images looked at."""
    document = {
        "val_fraction": fraction,
        "seed": seed,
        "train": [sample.image_path.name for sample in split.train],
        "validation": [sample.image_path.name for sample in split.validation],
    }
    path.write_text(json.dumps(document, indent=1))
