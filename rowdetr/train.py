"""Training RowDetr: one readable loop (nanoGPT style), resumable at any epoch boundary.

    rowdetr train --preset demo --data runs/data/train --val runs/data/val --out runs/demo

What it does, top to bottom: scan the data (bad files stop it, or are skipped with --skip-bad);
build the model and AdamW with a lower backbone learning rate and no weight decay on norms and
biases; warm-up then cosine schedule; per step the set criterion, gradient clipping, an EMA of
the weights; mixed precision on a GPU; after every epoch `last.pt` and `history.json`, and (every
epoch, or every `val_every_minutes`) validation metrics with the EMA weights, `best.pt` (by TuSimple
F1, then LPD) and `training.png`.
`--resume OUT/last.pt` continues with the same optimizer, schedule, EMA and RNG state; `last.pt` is
also written within an epoch every `checkpoint_minutes`, so an interrupted run resumes mid-epoch.
A fine-tune (`--init CKPT`, see rowdetr.finetune) may freeze part of the model for its first epochs,
mix synthetic images into every epoch, hold out a share of its labeled images for validation, and
stop after `max_minutes` (its learning rate annealed by then) with a last.pt that resumes where it
stopped.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
import time
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import ConcatDataset, DataLoader
from tqdm import tqdm

from rowdetr.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint
from rowdetr.criterion import LossWeights, SetCriterion
from rowdetr.data.augment import AugmentConfig
from rowdetr.data.dataset import RowDataset, SampleRecord, collate, scan_dataset
from rowdetr.data.labels import ImageLabels, RowLabel
from rowdetr.finetune import (
    PartFreeze,
    SettingError,
    SyntheticMix,
    at_input_size,
    check_settings,
    parse_mix,
    split_validation,
    write_split,
)
from rowdetr.inference import Predictor
from rowdetr.metrics import eval_image, evaluate
from rowdetr.model import RowDetr, RowDetrConfig, build_model, get_config, load_backbone_weights, normalize_images


@dataclass
class TrainConfig:
    """Every training setting; a preset gives defaults that work, a TOML file or flags override."""

    name: str = "rowdetr"  # prefix of the model_version
    model: dict[str, Any] = field(default_factory=lambda: {"preset": "demo"})  # preset + overrides
    epochs: int = 60
    batch_size: int = 8
    lr: float = 4e-4
    backbone_lr_factor: float = 0.1
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    min_lr_factor: float = 0.05
    grad_clip: float = 0.1
    ema_decay: float = 0.999
    ema_warmup_steps: int = 500
    amp: bool = True  # only on CUDA
    workers: int = 2
    checkpoint_minutes: float = 10.0  # last.pt within an epoch this often (0: at epoch ends only)
    seed: int = 0
    threshold: float = 0.5  # for validation metrics
    augment: dict[str, Any] = field(default_factory=dict)  # AugmentConfig overrides
    loss: dict[str, Any] = field(default_factory=dict)  # LossWeights overrides
    val_limit: int = 200  # validate on at most this many images
    freeze: str | None = None  # "backbone" or "all-but-heads": held fixed for the first freeze_epochs epochs
    freeze_epochs: int = 0
    mix: str | None = None  # "PRESET:N": N new synthetic images of that preset in every epoch, against forgetting
    max_minutes: float | None = None  # stop cleanly after this long (checked between batches); the schedule fits it
    val_every_minutes: float = 0.0  # validate (and plot) at most this often, and always at the end; 0: every epoch
    val_fraction: float | None = None  # without a validation folder: hold out this share of the labeled images
    # the model's input (W, H) instead of its preset's or its --init checkpoint's: every weight fits any size,
    # so a fine-tune can move a model to a resolution that sees the plants better
    input_size: tuple[int, int] | None = None

    def model_config(self) -> RowDetrConfig:
        options = dict(self.model)
        return get_config(options.pop("preset", "demo"), **options)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training setting(s) {unknown}; known: {sorted(known)}")
        augmentations = {f.name for f in dataclasses.fields(AugmentConfig)}
        unknown = sorted(set(data.get("augment", {})) - augmentations)
        if unknown:
            raise ValueError(f"[augment]: unknown augmentation(s) {unknown}; known: {sorted(augmentations)}")
        try:
            AugmentConfig(**data.get("augment", {}))
        except ValueError as error:
            raise ValueError(f"[augment] {error}") from None
        return cls(**data)


TRAIN_PRESETS: dict[str, TrainConfig] = {
    "tiny": TrainConfig(name="tiny", model={"preset": "tiny"}, epochs=5, batch_size=4, warmup_steps=10,
                        ema_warmup_steps=10, workers=0, val_limit=20),
    "demo": TrainConfig(name="demo", model={"preset": "demo"}, epochs=30, workers=1, val_limit=100),
    # The demo model's layout, wider and at 448x256 with 60 queries: fields of 20-50 narrow rows need
    # more queries and pixels than the demo's 30 at 320x192, and it still trains on a CPU.
    "field": TrainConfig(name="field", model={"preset": "demo", "input_width": 448, "input_height": 256,
                                              "tiny_channels": [64, 128, 256], "tiny_depth": 2, "d_model": 96,
                                              "encoder_ffn": 384, "decoder_ffn": 384, "num_queries": 60},
                         epochs=30, workers=1, val_limit=100),
    "full": TrainConfig(name="rowdetr-r18", model={"preset": "full"}, epochs=750, batch_size=32, lr=2e-4,
                        warmup_steps=2000, ema_decay=0.9999, ema_warmup_steps=2000, workers=8),
    "fast": TrainConfig(name="rowdetr-r18-fast", model={"preset": "fast"}, epochs=750, batch_size=32, lr=2e-4,
                        warmup_steps=2000, ema_decay=0.9999, ema_warmup_steps=2000, workers=8),
}


def load_train_config(preset: str | None = None, path: Path | str | None = None) -> TrainConfig:
    """A preset, or a TOML file (which may name a `preset` to start from)."""
    data: dict[str, Any] = {}
    if path is not None:
        with open(path, "rb") as handle:
            data = tomllib.load(handle)
        preset = data.pop("preset", preset)
    base = TRAIN_PRESETS.get(preset or "demo")
    if base is None:
        raise ValueError(f"unknown training preset {preset!r}; choose one of {', '.join(TRAIN_PRESETS)}")
    merged = dataclasses.asdict(base) | data
    return TrainConfig.from_dict(merged)


class ModelEma:
    """Exponential moving average of the weights, with a warm-up so early steps are not frozen in."""

    def __init__(self, model: torch.nn.Module, decay: float, warmup_steps: int):
        self.module = copy.deepcopy(model).eval()
        for p in self.module.parameters():
            p.requires_grad_(False)
        self.decay, self.warmup_steps, self.updates = decay, warmup_steps, 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module, held: set[str] | frozenset[str] = frozenset()) -> None:
        """`held`: entries that did not train this step (a frozen part); they are copied, since blending a
        value with itself can round it away from what it was."""
        self.updates += 1
        decay = self.decay * (1 - math.exp(-self.updates / max(self.warmup_steps, 1)))
        source = model.state_dict()
        for name, value in self.module.state_dict().items():
            if value.dtype.is_floating_point and name not in held:
                value.mul_(decay).add_(source[name].detach(), alpha=1 - decay)
            else:
                value.copy_(source[name])


def build_optimizer(model: RowDetr, config: TrainConfig) -> torch.optim.AdamW:
    groups: dict[tuple[bool, bool], list[torch.nn.Parameter]] = {}
    for name, param in model.named_parameters():
        if not param.requires_grad:
            continue
        is_backbone = name.startswith("backbone.")
        no_decay = param.ndim <= 1 or name.endswith(".bias")
        groups.setdefault((is_backbone, no_decay), []).append(param)
    param_groups = [
        {
            "params": params,
            "lr": config.lr * (config.backbone_lr_factor if backbone else 1.0),
            "weight_decay": 0.0 if no_decay else config.weight_decay,
        }
        for (backbone, no_decay), params in groups.items()
    ]
    return torch.optim.AdamW(param_groups, lr=config.lr, betas=(0.9, 0.999))


def lr_factor(step: int, total_steps: int, config: TrainConfig, time_spent: float = 0.0) -> float:
    """Linear warm-up, then cosine from 1 down to min_lr_factor by the last step or by the end of the
    time budget, whichever comes first: `time_spent` is the budget's share used so far (0 without one).
    A run that stops on its budget thus ends annealed, not at its highest rate."""
    if step < config.warmup_steps:
        return (step + 1) / config.warmup_steps
    by_steps = (step - config.warmup_steps) / max(total_steps - config.warmup_steps, 1)
    progress = min(max(by_steps, time_spent), 1.0)
    return config.min_lr_factor + (1 - config.min_lr_factor) * 0.5 * (1 + math.cos(math.pi * progress))


def validate(model: RowDetr, model_config: RowDetrConfig, samples: list[SampleRecord], threshold: float,
             device: str) -> dict[str, float]:
    """Metrics of the (EMA) model on validation samples, at their original resolution."""
    predictor = Predictor(model, model_config, "validation", device)
    predictions = predictor.predict_batch([str(s.image_path) for s in samples], threshold=threshold)
    images = []
    for sample, prediction in zip(samples, predictions, strict=True):
        pred = ImageLabels(sample.stem, prediction.width, prediction.height,
                           [RowLabel(points=r.polyline, score=r.score, coeffs=r.coeffs) for r in prediction.rows])
        images.append(eval_image(sample.labels, pred))
    report = evaluate(images, model_config.degree)
    return {
        "tusimple_f1": report.tusimple.f1,
        "tusimple_rowdetr_f1": report.tusimple_rowdetr.f1,
        "lpd_fraction": report.lpd.lpd_fraction,
        "lpd_px": report.lpd.lpd_px,
        "mpd": report.mpd.mpd,
        "crda": report.crda.crda,
    }


def plot_history(history: list[dict[str, Any]], path: Path) -> None:
    """training.png: loss per epoch, and the validation F1 and LPD when there are any."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    epochs = [h["epoch"] for h in history]
    has_val = any("val" in h for h in history)
    fig, axes = plt.subplots(1, 2 if has_val else 1, figsize=(11 if has_val else 6, 4), squeeze=False)
    axes[0, 0].plot(epochs, [h["train_loss"] for h in history], marker="o", label="train loss")
    axes[0, 0].set_xlabel("epoch")
    axes[0, 0].set_yscale("log")
    axes[0, 0].set_title("training loss")
    axes[0, 0].grid(alpha=0.3)
    if has_val:
        val = [(h["epoch"], h["val"]) for h in history if "val" in h]
        ax = axes[0, 1]
        ax.plot([e for e, _ in val], [v["tusimple_f1"] for _, v in val], marker="o", label="TuSimple F1")
        ax.plot([e for e, _ in val], [v["crda"] for _, v in val], marker="s", label="CRDA")
        ax.set_ylim(0, 1)
        ax.set_xlabel("epoch")
        twin = ax.twinx()
        twin.plot([e for e, _ in val], [100 * v["lpd_fraction"] for _, v in val], color="tab:red", marker="^",
                  label="LPD (% of width)")
        twin.set_ylabel("LPD, % of width")
        ax.legend(loc="lower left")
        twin.legend(loc="upper right")
        ax.set_title("validation")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def is_better(current: dict[str, float], best: dict[str, float] | None) -> bool:
    if best is None:
        return True
    return (current["tusimple_f1"], -current["lpd_fraction"]) > (best["tusimple_f1"], -best["lpd_fraction"])


def train(
    config: TrainConfig,
    data_dir: Path | str,
    out_dir: Path | str,
    val_dir: Path | str | None = None,
    resume: Path | str | None = None,
    device: str | None = None,
    skip_bad: bool = False,
    backbone_weights: Path | str | None = None,
    init: Path | str | None = None,
    log=print,
) -> Path:
    """Train and return the path of the best checkpoint (the last one without validation).

    `init` starts from a checkpoint's model (its config and weights) with a fresh schedule: a
    fine-tune; `resume` continues a run where it stopped. Bad settings raise a SettingError before
    anything is written.
    """
    check_settings(config)
    if config.val_fraction is not None and val_dir is not None:
        raise SettingError("val_fraction", config.val_fraction, "give a validation folder or a fraction, not both")
    started = time.monotonic()
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    out_dir = Path(out_dir)
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    # OpenCV's thread pool does not survive fork(): a data-loading worker would hang in its first
    # cv2 call. One OpenCV thread here means no pool, and the workers use the cores instead.
    cv2.setNumThreads(1)
    if init is not None and resume is not None:
        raise CheckpointError(init, "give --init (start a new run from it) or --resume (continue a run), not both")
    initial = load_checkpoint(init, device) if init is not None else None
    if initial is not None:
        model_config = initial.config
    elif resume is not None:  # the run's own model, whatever the preset says now (it may have been a fine-tune)
        model_config = load_checkpoint(resume, device).config
    else:
        model_config = config.model_config()
    model_config = at_input_size(model_config, config.input_size, resumed=resume is not None)

    scan = scan_dataset(data_dir, model_config.degree, skip_bad)
    log(f"training images: {len(scan.samples)} (skipped {len(scan.skipped)} bad)")
    for bad in scan.skipped:
        log(f"  skipped {bad}")
    train_samples, val_samples = scan.samples, []
    if val_dir is not None:
        val_scan = scan_dataset(val_dir, model_config.degree, skip_bad)
        val_samples = val_scan.samples[: config.val_limit]
        log(f"validation images: {len(val_samples)} (skipped {len(val_scan.skipped)} bad)")
    split = None if config.val_fraction is None else split_validation(scan.samples, config.val_fraction, config.seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    if split is not None:
        write_split(out_dir / "split.json", split, config.val_fraction, config.seed)
        train_samples, val_samples = split.train, split.validation[: config.val_limit]
        log(f"validation split: {len(split.validation)} of the {len(scan.samples)} labeled images held out, "
            f"{len(train_samples)} train (listed in {out_dir / 'split.json'})")

    augment_config = AugmentConfig(**config.augment)
    input_size = (model_config.input_width, model_config.input_height)
    parts: list[RowDataset] = [RowDataset(train_samples, input_size, model_config.degree, augment_config,
                                          config.seed)]
    mix = parse_mix(config.mix)
    if mix is not None:
        parts.append(SyntheticMix(mix, input_size, model_config.degree, augment_config, config.seed))
        log(f"synthetic mix: {mix.count} new {mix.preset} images in every epoch (training only)")
    dataset = ConcatDataset(parts)
    generator = torch.Generator().manual_seed(config.seed)
    loader = DataLoader(dataset, batch_size=config.batch_size, shuffle=True, drop_last=len(dataset) > config.batch_size,
                        num_workers=config.workers, collate_fn=collate, generator=generator,
                        persistent_workers=False)  # workers re-fork each epoch and see set_epoch

    model = build_model(model_config).to(device)
    if initial is not None:
        model.load_state_dict(initial.model.state_dict())
        log(f"initialized from {init} ({initial.model_version})")
    elif backbone_weights is not None and resume is None:
        report = load_backbone_weights(model.backbone, backbone_weights)
        log(f"backbone weights: {report}")
    optimizer = build_optimizer(model, config)  # before any freeze: released parameters join it then
    freeze = PartFreeze(config.freeze, config.freeze_epochs) if config.freeze is not None else None
    base_lrs = [g["lr"] for g in optimizer.param_groups]
    ema = ModelEma(model, config.ema_decay, config.ema_warmup_steps)
    criterion = SetCriterion(LossWeights(**config.loss))
    use_amp = config.amp and device.startswith("cuda")
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)

    steps_per_epoch = len(loader)
    total_steps = steps_per_epoch * config.epochs
    start_epoch, step, resumed_batches = 0, 0, 0
    seconds_before = 0.0  # of the run's earlier parts, when it resumes
    epoch_shuffle = None  # the loader's RNG state at the start of an epoch cut short by a checkpoint
    history: list[dict[str, Any]] = []
    best: dict[str, float] | None = None
    initialized_from = initial.model_version if initial is not None else None
    if resume is not None:
        state = read_checkpoint(resume).get("training")
        if state is None:
            raise CheckpointError(resume, "has no training state to resume from (is it an exported model?)")
        model.load_state_dict(state["model"])
        ema.module.load_state_dict(load_checkpoint(resume, device).model.state_dict())
        ema.updates = state["ema_updates"]
        optimizer.load_state_dict(state["optimizer"])
        scaler.load_state_dict(state["scaler"])
        start_epoch, step, history, best = state["epoch"], state["step"], state["history"], state["best"]
        initialized_from = state.get("initialized_from")
        seconds_before = state.get("seconds_trained", 0.0)
        torch.set_rng_state(state["torch_rng"])
        generator.set_state(state["loader_rng"])
        resumed_batches = state.get("batches_done", 0)
        if resumed_batches:
            epoch_shuffle, resumed_torch_rng = state["epoch_loader_rng"], state["torch_rng"]
        log(f"resumed from {resume} at epoch {start_epoch + 1}, batch {resumed_batches}, step {step}")

    best_path, last_path = out_dir / "best.pt", out_dir / "last.pt"
    deadline = started + 60 * config.max_minutes if config.max_minutes is not None else math.inf
    budget_seconds = seconds_before + (deadline - started)  # the whole run's, earlier parts included
    stop_reason: str | None = None
    last_reported = -math.inf  # when the last validation and plot were made

    def seconds_trained() -> float:
        return seconds_before + time.monotonic() - started

    def training_state(epochs_done: int, batches_done: int, loader_rng: torch.Tensor,
                       epoch_loader_rng: torch.Tensor | None) -> dict[str, Any]:
        """Everything `resume` needs; `batches_done` > 0 for a checkpoint within an epoch."""
        return {
            "model": model.state_dict(),
            "ema_updates": ema.updates,
            "optimizer": optimizer.state_dict(),
            "scaler": scaler.state_dict(),
            "epoch": epochs_done,
            "step": step,
            "batches_done": batches_done,
            "epoch_loader_rng": epoch_loader_rng,
            "history": history,
            "best": best,
            "train_config": dataclasses.asdict(config),
            "initialized_from": initialized_from,
            "seconds_trained": seconds_trained(),
            "torch_rng": torch.get_rng_state(),
            "loader_rng": loader_rng,
        }

    for epoch in range(start_epoch, config.epochs):
        model.train()
        held = freeze.apply(model, epoch) if freeze is not None else set()
        if freeze is not None and epoch in (start_epoch, freeze.epochs):
            log(f"epoch {epoch + 1}: {freeze.part + ' frozen' if held else 'every part trains'}")
        for part in parts:
            part.set_epoch(epoch)
        losses: list[float] = []
        began = time.perf_counter()
        skip = resumed_batches if epoch == start_epoch else 0
        if skip:  # the epoch a checkpoint cut short: the same shuffle, its first batches already trained on
            generator.set_state(epoch_shuffle)
        at_start = generator.get_state()  # the loader's iterator draws this epoch's shuffle from it
        batches = iter(loader)
        for _ in range(skip):
            next(batches)
        if skip:
            torch.set_rng_state(resumed_torch_rng)  # as it was when the checkpoint was written
        last_saved = time.monotonic()
        bar = tqdm(batches, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", dynamic_ncols=True,
                   total=steps_per_epoch, initial=skip)
        for batch_index, (images, targets) in enumerate(bar, start=skip):
            factor = lr_factor(step, total_steps, config, seconds_trained() / budget_seconds)
            for group, base_lr in zip(optimizer.param_groups, base_lrs, strict=True):
                group["lr"] = base_lr * factor
            images = normalize_images(images.to(device, non_blocking=True))
            targets = [t.to(device) for t in targets]
            with torch.autocast("cuda", dtype=torch.float16, enabled=use_amp):
                output = model(images, targets=targets)
            loss = criterion(output, targets)
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss.total).backward()
            scaler.unscale_(optimizer)
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
            scaler.step(optimizer)
            scaler.update()
            ema.update(model, held)
            step += 1
            losses.append(loss.terms["total"])
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}", lr=f"{optimizer.param_groups[0]['lr']:.1e}")
            due = config.checkpoint_minutes > 0 and time.monotonic() - last_saved >= 60 * config.checkpoint_minutes
            if due and batch_index + 1 < steps_per_epoch:
                save_checkpoint(last_path, ema.module, model_config, config.name,
                                training_state(epoch, batch_index + 1, generator.get_state(), at_start))
                last_saved = time.monotonic()
            if time.monotonic() >= deadline:
                stop_reason = (f"stopped: --max-minutes {config.max_minutes:g} reached in epoch {epoch + 1}, after "
                               f"batch {batch_index + 1} of {steps_per_epoch} (step {step}); "
                               f"continue with --resume {last_path}")
                break
        bar.close()
        if stop_reason is not None and batch_index + 1 < steps_per_epoch:  # within the epoch: resumes there
            improved = not val_samples
            if val_samples:  # the partial epoch's weights may be the best yet: the budget is spent on them
                current = validate(ema.module, model_config, val_samples, config.threshold, device)
                log(json.dumps({"epoch": epoch + 1, "batches": batch_index + 1, "step": step, "val": current}))
                improved = is_better(current, best)
                best = current if improved else best
            state = training_state(epoch, batch_index + 1, generator.get_state(), at_start)
            version = save_checkpoint(last_path, ema.module, model_config, config.name, state)
            if improved:
                save_checkpoint(best_path, ema.module, model_config, config.name, state)
                log(f"saved {best_path} ({version})")
            log(stop_reason)
            break
        record: dict[str, Any] = {
            "epoch": epoch + 1,
            "step": step,
            "train_loss": float(np.mean(losses)) if losses else float("nan"),
            "seconds": time.perf_counter() - began,
            "images_per_second": len(dataset) / max(time.perf_counter() - began, 1e-9),
        }
        # Epochs of a few labeled images last seconds: validating and plotting each of them would take
        # as long as training it, so they wait for val_every_minutes, and the last epoch always has them.
        report = (epoch + 1 == config.epochs or stop_reason is not None
                  or time.monotonic() - last_reported >= 60 * config.val_every_minutes)
        if report and val_samples:
            record["val"] = validate(ema.module, model_config, val_samples, config.threshold, device)
        history.append(record)
        log(json.dumps(record))

        improved = "val" in record and is_better(record["val"], best)
        if improved:
            best = record["val"]
        state = training_state(epoch + 1, 0, generator.get_state(), None)
        version = save_checkpoint(last_path, ema.module, model_config, config.name, state)
        if improved or not val_samples:
            save_checkpoint(best_path, ema.module, model_config, config.name, state)
            log(f"saved {best_path} ({version})")
        (out_dir / "history.json").write_text(json.dumps(history, indent=1))
        if report:
            plot_history(history, out_dir / "training.png")
            last_reported = time.monotonic()
        if stop_reason is not None:
            log(stop_reason)
            break
    return best_path if best_path.exists() else last_path


def export_checkpoint(source: Path | str, destination: Path | str) -> str:
    """Keep only what prediction needs (config, EMA weights, version): the shipped demo model."""
    loaded = load_checkpoint(source)
    name = loaded.model_version.rsplit("-", 1)[0]
    return save_checkpoint(destination, loaded.model, loaded.config, name)
