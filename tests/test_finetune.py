"""Fine-tuning on the command line: frozen parts, a synthetic mix, a time budget, a held-out split, a new input
size, bad values.

Each run is a tiny model (or the demo model) on a few small synthetic images for a few steps.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest
import torch

from rowdetr.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from rowdetr.cli import main
from rowdetr.data.dataset import scan_dataset
from rowdetr.data.synthetic import generate, write_dataset
from rowdetr.finetune import MixSpec, SyntheticMix
from rowdetr.inference import Predictor
from rowdetr.model import build_model, tiny_config
from rowdetr.train import validate
from rowdetr.weights import DEMO_CHECKPOINT

HEADS = ("query_selection.score_head.", "query_selection.poly_head.", "decoder.curve_heads.", "decoder.score_heads.")


@pytest.fixture
def labeled(tmp_path: Path) -> Path:
    """Six labeled images at the tiny model's input size."""
    write_dataset("easy", 6, 11, (160, 96), tmp_path / "labeled", progress=False)
    return tmp_path / "labeled"


@pytest.fixture
def start(tmp_path: Path) -> Path:
    """A tiny model to fine-tune, as an exported checkpoint (weights and config only)."""
    torch.manual_seed(3)
    config = tiny_config()
    save_checkpoint(tmp_path / "start.pt", build_model(config), config, "tiny")
    return tmp_path / "start.pt"


def finetune_args(start: Path, data: Path, out: Path, *extra: str) -> list[str]:
    return ["train", "--preset", "tiny", "--init", str(start), "--data", str(data), "--out", str(out),
            "--batch-size", "2", "--workers", "0", *extra]


def is_frozen(name: str, part: str) -> bool:
    if part == "backbone":
        return name.startswith("backbone.")
    return not name.startswith(HEADS)


def changed(before: dict[str, torch.Tensor], after: dict[str, torch.Tensor], names: list[str]) -> list[str]:
    return [name for name in names if not torch.equal(before[name], after[name])]


@pytest.mark.parametrize("part", ["backbone", "all-but-heads"])
def test_a_frozen_part_holds_still_for_its_epochs_and_trains_after(start, labeled, tmp_path, capsys, part):
    out = tmp_path / "run"
    freeze = ["--freeze", part, "--freeze-epochs", "1"]
    assert main(finetune_args(start, labeled, out, "--epochs", "1", *freeze)) == 0
    initial = load_checkpoint(start).model.state_dict()
    frozen = [name for name in initial if is_frozen(name, part)]  # parameters and batch statistics
    trained = [name for name in initial if not is_frozen(name, part)]
    for weights in (load_checkpoint(out / "last.pt").model.state_dict(),  # the EMA weights predictions use
                    read_checkpoint(out / "last.pt")["training"]["model"]):  # the weights the optimizer moves
        assert changed(initial, weights, frozen) == [], f"{part} frozen in epoch 1"
        assert len(changed(initial, weights, trained)) > 0.5 * len(trained), "the rest trains meanwhile"
    assert f"epoch 1: {part} frozen" in capsys.readouterr().out

    resumed = finetune_args(start, labeled, out, "--epochs", "2", *freeze)
    resumed[resumed.index("--init"):resumed.index("--init") + 2] = ["--resume", str(out / "last.pt")]
    assert main(resumed) == 0
    after = read_checkpoint(out / "last.pt")["training"]["model"]
    frozen_params = [name for name, _ in build_model(tiny_config()).named_parameters() if is_frozen(name, part)]
    assert len(changed(initial, after, frozen_params)) > 0.8 * len(frozen_params), f"{part} trains from epoch 2 on"
    assert "epoch 2: every part trains" in capsys.readouterr().out


def test_a_mix_adds_new_synthetic_images_to_every_epoch_of_training(start, labeled, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(finetune_args(start, labeled, out, "--epochs", "1", "--mix", "easy:4", "--val-fraction", "0.34")) == 0
    log = capsys.readouterr().out
    assert "validation split: 2 of the 6 labeled images held out, 4 train" in log
    assert "synthetic mix: 4 new easy images in every epoch" in log
    history = json.loads((out / "history.json").read_text())
    assert history[0]["step"] == (4 + 4) // 2, "4 labeled and 4 synthetic images in batches of 2"
    assert "val" in history[0]
    split = json.loads((out / "split.json").read_text())
    assert sorted(split["train"] + split["validation"]) == sorted(p.name for p in (labeled / "images").iterdir())

    def epoch_images(mix: SyntheticMix, epoch: int) -> torch.Tensor:
        mix.set_epoch(epoch)
        items = [mix[i] for i in range(len(mix))]
        assert all(len(targets) > 0 for _, targets in items), "every mixed image comes with its rows"
        return torch.stack([image for image, _ in items])

    def mix(seed: int) -> SyntheticMix:
        return SyntheticMix(MixSpec("easy", 3), (160, 96), 2, None, seed)

    first = epoch_images(mix(0), 0)
    assert first.shape == (3, 3, 96, 160)
    assert torch.equal(first, epoch_images(mix(0), 0)), "the same seed and epoch give the same images"
    assert not torch.equal(first, epoch_images(mix(0), 1)), "new images every epoch"
    assert not torch.equal(first, epoch_images(mix(1), 0)), "another seed, other images"
    assert not torch.equal(first[0], first[1]) and not torch.equal(first[1], first[2]), "no image twice in an epoch"


def test_max_minutes_stops_after_the_first_batch_with_a_checkpoint_that_resumes(start, labeled, tmp_path, capsys):
    out = tmp_path / "run"
    args = finetune_args(start, labeled, out, "--epochs", "2", "--val-fraction", "0.34")
    assert main([*args, "--max-minutes", "0.001"]) == 0
    log = capsys.readouterr().out
    assert "stopped: --max-minutes 0.001 reached in epoch 1, after batch 1 of 2" in log
    state = read_checkpoint(out / "last.pt")["training"]
    assert (state["epoch"], state["batches_done"], state["step"]) == (0, 1, 1)
    assert load_checkpoint(out / "last.pt").model_version.startswith("tiny-")
    assert load_checkpoint(out / "best.pt").model_version.startswith("tiny-"), "validated when it stopped"
    split = json.loads((out / "split.json").read_text())

    payload = read_checkpoint(out / "last.pt")
    payload["training"]["seconds_trained"] = 600.0  # as if the first part had run ten minutes
    torch.save(payload, out / "last.pt")
    resumed = [*args[: args.index("--init")], "--resume", str(out / "last.pt"), *args[args.index("--init") + 2:]]
    assert main(resumed) == 0
    assert json.loads((out / "split.json").read_text()) == split, "the same seed, the same split"
    assert "resumed from" in capsys.readouterr().out
    assert [h["step"] for h in json.loads((out / "history.json").read_text())] == [2, 4]
    assert read_checkpoint(out / "last.pt")["training"]["seconds_trained"] >= 600, \
        "the time trained before the stop counts towards the budget's schedule"


def test_max_minutes_later_in_a_run_keeps_its_best_checkpoint(start, labeled, tmp_path, capsys):
    out = tmp_path / "run"
    args = finetune_args(start, labeled, out, "--val-fraction", "0.34", "--batch-size", "4")
    assert main([*args, "--epochs", "1"]) == 0
    best_before = read_checkpoint(out / "best.pt")["training"]["best"]
    resume = [*args[: args.index("--init")], "--resume", str(out / "last.pt"), *args[args.index("--init") + 2:]]
    assert main([*resume, "--epochs", "5", "--max-minutes", "0.001"]) == 0
    assert "stopped: --max-minutes 0.001 reached in epoch 2, after batch 1 of 1" in capsys.readouterr().out
    history = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2], "the epoch that ran out of time ends as usual, then it stops"
    best = read_checkpoint(out / "best.pt")["training"]
    assert best["epoch"] in (1, 2) and load_checkpoint(out / "best.pt").model_version.startswith("tiny-")
    assert best["best"] in (best_before, history[1]["val"])


def test_a_run_that_stops_on_its_time_budget_ends_at_its_lowest_learning_rate(start, labeled, tmp_path, capsys):
    out, settings = tmp_path / "run", tmp_path / "train.toml"
    settings.write_text('preset = "tiny"\nwarmup_steps = 0\nmin_lr_factor = 0.05\n')
    args = finetune_args(start, labeled, out, "--epochs", "1000", "--max-minutes", "0.25")
    args[args.index("--preset"):args.index("--preset") + 2] = ["--config", str(settings)]
    assert main(args) == 0
    assert "stopped: --max-minutes 0.25 reached" in capsys.readouterr().out
    state = read_checkpoint(out / "last.pt")["training"]
    assert state["step"] >= 1
    head_group = max(state["optimizer"]["param_groups"], key=lambda group: group["lr"])
    # 1000 planned epochs are barely begun: a schedule that followed the steps alone would still be near 4e-4.
    # Its last step began shortly before the deadline (how shortly depends on the machine's load): the
    # rate is near its floor of 0.05 x 4e-4 by then, and well below half its peak on any machine.
    assert head_group["lr"] < 0.5 * 4e-4, "annealed over the time budget"
    assert state["seconds_trained"] >= 15.0


def test_val_every_minutes_validates_quick_epochs_less_often_and_always_the_last(start, labeled, tmp_path):
    out = tmp_path / "run"
    assert main(finetune_args(start, labeled, out, "--epochs", "3", "--val-fraction", "0.34",
                              "--val-every-minutes", "60")) == 0
    history = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2, 3]
    assert ["val" in h for h in history] == [True, False, True], "the first epoch, then not before 60 minutes, the last"
    assert read_checkpoint(out / "best.pt")["training"]["epoch"] in (1, 3), "the best of the validated epochs"
    assert (out / "training.png").exists()


def test_the_best_checkpoint_is_the_one_that_did_best_on_the_held_out_split(tmp_path):
    data = tmp_path / "labeled"
    write_dataset("easy", 6, 11, (320, 192), data, progress=False)
    out = tmp_path / "run"
    args = ["train", "--preset", "demo", "--init", str(DEMO_CHECKPOINT), "--data", str(data), "--out", str(out),
            "--epochs", "2", "--batch-size", "4", "--workers", "0", "--lr", "0.03", "--val-fraction", "0.34"]
    assert main(args) == 0

    split = json.loads((out / "split.json").read_text())
    assert len(split["validation"]) == 2 and len(split["train"]) == 4
    assert not set(split["validation"]) & set(split["train"])
    history = json.loads((out / "history.json").read_text())
    ranked = max(history, key=lambda h: (h["val"]["tusimple_f1"], -h["val"]["lpd_fraction"]))
    best = read_checkpoint(out / "best.pt")["training"]
    assert best["epoch"] == ranked["epoch"]
    assert best["best"] == ranked["val"]

    held_out = [s for s in scan_dataset(data).samples if s.image_path.name in split["validation"]]
    model = load_checkpoint(out / "best.pt")
    metrics = validate(model.model, model.config, held_out, 0.5, "cpu")
    assert metrics == pytest.approx(best["best"]), "its metrics are those of the held-out images"
    assert metrics["tusimple_f1"] > 0.5, "the demo model finds rows on easy images"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--mix", "mixed:x"], "--mix mixed:x: N must be a whole number of images, got 'x'"),
        (["--mix", "meadow:8"], "--mix meadow:8: unknown synthetic preset 'meadow'; choose one of easy"),
        (["--mix", "heldout:8"], "--mix heldout:8: preset 'heldout' is for evaluation only"),
        (["--mix", "field"], "--mix field: expected PRESET:N"),
        (["--mix", "field:0"], "--mix field:0: N must be at least 1"),
        (["--val-fraction", "1"], "--val-fraction 1.0: must lie strictly between 0 and 1"),
        (["--val-fraction", "0"], "--val-fraction 0.0: must lie strictly between 0 and 1"),
        (["--val-fraction", "0.95"], "--val-fraction 0.95: holds out 6 of the 6 labeled images, leaving none"),
        (["--val-fraction", "0.2", "--val", "LABELED"], "--val-fraction 0.2: give a validation folder or a fraction"),
        (["--freeze", "encoder", "--freeze-epochs", "1"], "--freeze encoder: choose backbone or all-but-heads"),
        (["--freeze", "backbone"], "--freeze-epochs 0: --freeze backbone needs the number of epochs it lasts"),
        (["--freeze-epochs", "2"], "--freeze-epochs 2: needs --freeze backbone or all-but-heads"),
        (["--max-minutes", "0"], "--max-minutes 0.0: must be more than 0"),
        (["--val-every-minutes", "-1"], "--val-every-minutes -1.0: must be 0 (every epoch) or more"),
        (["--input-size", "200x96"], "--input-size 200x96: the input size is 200x96 (W x H): both sides must be "
                                     "positive multiples of 32"),
    ],
)
def test_bad_fine_tuning_values_are_refused_before_anything_is_written(start, labeled, tmp_path, capsys, extra,
                                                                       message):
    extra = [str(labeled) if item == "LABELED" else item for item in extra]
    out = tmp_path / "run"
    assert main(finetune_args(start, labeled, out, "--epochs", "1", *extra)) == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.startswith("rowdetr train: error: ")
    assert not out.exists(), "nothing trained, nothing written"


def test_a_fine_tune_at_a_new_input_size_keeps_the_weights_and_predicts_at_that_size(start, labeled, tmp_path,
                                                                                     capsys):
    """--input-size moves a model to another resolution: its weights as they were, the new size in its checkpoint,
    images resized to that size before the network; a run resumed at another size is refused."""
    out = tmp_path / "run"
    assert main(finetune_args(start, labeled, out, "--epochs", "1", "--lr", "0", "--input-size", "224x128")) == 0

    before, after = load_checkpoint(start), load_checkpoint(out / "last.pt")
    assert (after.config.input_width, after.config.input_height) == (224, 128)
    assert dataclasses.replace(after.config, input_width=160, input_height=96) == before.config, "only the size"
    weights = before.model.state_dict()
    changed = [k for k, v in after.model.state_dict().items()
               if k.endswith(".weight") and not torch.allclose(v, weights[k], rtol=0, atol=1e-6)]
    assert changed == [], "with lr 0 the weights are the checkpoint's (to the rounding of its average)"
    predictor, image = Predictor.from_checkpoint(out / "last.pt"), generate("easy", 5, (320, 192)).image
    assert predictor.prepare(image).pixels.shape[:2] == (128, 224)
    assert predictor.predict(image, threshold=0.0).rows, "it predicts at that size"

    resumed = ["train", "--preset", "tiny", "--data", str(labeled), "--out", str(out), "--resume", str(out / "last.pt"),
               "--epochs", "2", "--batch-size", "2", "--workers", "0", "--input-size", "160x96"]
    assert main(resumed) == 2
    assert "--input-size 160x96: the run being resumed trains at 224x128" in capsys.readouterr().err
    assert [h["epoch"] for h in json.loads((out / "history.json").read_text())] == [1], "nothing trained"
