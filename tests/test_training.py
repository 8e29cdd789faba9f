"""Training: a tiny model overfits four images; `rowdetr train` handles bad data and resumes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from rowdetr.checkpoint import load_checkpoint, read_checkpoint
from rowdetr.cli import main
from rowdetr.criterion import SetCriterion
from rowdetr.data.dataset import fit_targets
from rowdetr.data.synthetic import generate, write_dataset
from rowdetr.inference import Predictor
from rowdetr.metrics.rows import EvalRow, vertex_errors
from rowdetr.model import build_model, normalize_images, tiny_config


def test_overfitting_four_images_brings_the_loss_down_and_the_rows_onto_the_truth():
    torch.manual_seed(0)
    config = tiny_config()
    width, height = config.input_width, config.input_height
    samples = [generate("easy", seed, (width, height)) for seed in range(4)]
    images = normalize_images(torch.stack([torch.from_numpy(s.image).permute(2, 0, 1) for s in samples]))
    targets = [fit_targets(s.rows, width, height, config.degree) for s in samples]
    model = build_model(config).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
    criterion = SetCriterion()
    losses = []
    for _ in range(200):
        loss = criterion(model(images, targets=targets), targets)
        optimizer.zero_grad()
        loss.total.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 0.5)
        optimizer.step()
        losses.append(loss.terms["total"])
    assert np.mean(losses[-10:]) < np.mean(losses[:3]) / 5

    predictor = Predictor(model, config, "overfit")
    row_errors = []
    for sample in samples:
        rows = predictor.predict(sample.image, threshold=0.5).rows
        assert len(rows) == len(sample.rows)
        for truth in sample.rows:
            row_errors.append(min(np.nanmean(vertex_errors(EvalRow(truth), EvalRow(r.polyline))) for r in rows))
    # Pixels in a 160x96 image: every row within 5 % of the width, on average within 2.5 %.
    assert max(row_errors) < 8.0
    assert np.mean(row_errors) < 4.0


@pytest.fixture
def small_set(tmp_path: Path) -> Path:
    write_dataset("easy", 6, 11, (160, 96), tmp_path / "data", progress=False)
    return tmp_path / "data"


def train_args(data: Path, out: Path, *extra: str) -> list[str]:
    return ["train", "--preset", "tiny", "--data", str(data), "--out", str(out), "--epochs", "1", *extra]


def test_train_writes_checkpoints_history_and_plot_and_resumes(small_set, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(train_args(small_set, out, "--val", str(small_set))) == 0
    for name in ("best.pt", "last.pt", "history.json", "training.png"):
        assert (out / name).is_file()
    assert (out / "training.png").read_bytes()[:4] == b"\x89PNG"
    history = json.loads((out / "history.json").read_text())
    assert len(history) == 1
    assert "tusimple_f1" in history[0]["val"]

    resumed = train_args(small_set, out, "--resume", str(out / "last.pt"))
    resumed[resumed.index("--epochs") + 1] = "2"
    assert main(resumed) == 0
    history = json.loads((out / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1, 2]
    assert history[1]["step"] == 2 * history[0]["step"]
    assert "resumed from" in capsys.readouterr().out
    assert Predictor.from_checkpoint(out / "last.pt").model_version.startswith("tiny-")


def test_a_run_killed_within_an_epoch_resumes_there_and_ends_as_if_never_stopped(tmp_path, monkeypatch):
    import rowdetr.train as training

    write_dataset("easy", 8, 11, (160, 96), tmp_path / "data", progress=False)

    def args(out: Path, *extra: str) -> list[str]:
        return ["train", "--preset", "tiny", "--data", str(tmp_path / "data"), "--out", str(out), "--epochs", "2",
                "--batch-size", "2", "--checkpoint-minutes", "1e-9", *extra]  # a checkpoint after every batch

    whole, cut = tmp_path / "whole", tmp_path / "cut"
    assert main(args(whole)) == 0
    save = training.save_checkpoint
    written = []

    def save_then_die(path, *rest, **named):  # the machine goes down right after the third checkpoint
        version = save(path, *rest, **named)
        written.append(path)
        if len(written) == 3:
            raise KeyboardInterrupt
        return version

    monkeypatch.setattr(training, "save_checkpoint", save_then_die)
    with pytest.raises(KeyboardInterrupt):
        main(args(cut))
    monkeypatch.undo()
    state = read_checkpoint(cut / "last.pt")["training"]
    assert (state["epoch"], state["batches_done"], state["step"]) == (0, 3, 3), "in the first epoch, after 3 batches"

    assert main(args(cut, "--resume", str(cut / "last.pt"))) == 0
    finished = load_checkpoint(cut / "last.pt").model.state_dict()
    expected = load_checkpoint(whole / "last.pt").model.state_dict()
    differing = [name for name, tensor in expected.items() if not torch.equal(tensor, finished[name])]
    assert differing == [], "the same weights as the run that was never stopped"
    steps = [h["step"] for h in json.loads((cut / "history.json").read_text())]
    assert steps == [h["step"] for h in json.loads((whole / "history.json").read_text())] == [4, 8]


def test_init_fine_tunes_a_checkpoint_with_a_fresh_schedule_and_its_own_model(small_set, tmp_path, capsys):
    """--init takes the checkpoint's model config and weights whatever the preset says, and starts at step 0."""
    base = tmp_path / "base"
    assert main(train_args(small_set, base)) == 0
    tuned = tmp_path / "tuned"
    args = ["train", "--preset", "demo", "--data", str(small_set), "--out", str(tuned), "--epochs", "1",
            "--init", str(base / "last.pt"), "--lr", "0", "--batch-size", "4", "--workers", "0"]
    assert main(args) == 0

    start, result = load_checkpoint(base / "last.pt"), load_checkpoint(tuned / "last.pt")
    assert result.config == start.config, "the checkpoint's model, not the demo preset's"
    weights = {k: v for k, v in start.model.state_dict().items() if k.endswith(".weight")}
    changed = [k for k, v in result.model.state_dict().items() if k in weights and not torch.equal(v, weights[k])]
    assert changed == [], "with lr 0 the fine-tune keeps the checkpoint's weights"
    history = json.loads((tuned / "history.json").read_text())
    assert [h["epoch"] for h in history] == [1]
    assert history[0]["step"] == json.loads((base / "history.json").read_text())[0]["step"]
    assert read_checkpoint(tuned / "last.pt")["training"]["initialized_from"] == start.model_version
    assert "initialized from" in capsys.readouterr().out

    resumed = [*args[:-8], "--resume", str(tuned / "last.pt"), "--batch-size", "4", "--workers", "0"]
    resumed[resumed.index("--epochs") + 1] = "2"
    assert main(resumed) == 0, "a fine-tune resumes with its own model"
    assert read_checkpoint(tuned / "last.pt")["training"]["initialized_from"] == start.model_version

    both = [*args, "--resume", str(tuned / "last.pt")]
    assert main(both) == 2
    assert "not both" in capsys.readouterr().err


def break_sample(data: Path, how: str) -> Path:
    label = data / "labels" / sorted(p.name for p in (data / "labels").iterdir())[2]
    image = data / "images" / (label.stem + ".jpg")
    document = json.loads(label.read_text())
    if how == "unreadable image":
        image.write_bytes(b"\xff\xd8\xff not a jpeg")
        return image
    if how == "unparsable label":
        label.write_text(document.__repr__())
    elif how == "too few points":
        document["labels"][0]["x"] = document["labels"][0]["x"][:2]
        document["labels"][0]["y"] = document["labels"][0]["y"][:2]
        label.write_text(json.dumps(document))
    elif how == "outside the image":
        document["labels"][0]["x"][0] = 500.0
        label.write_text(json.dumps(document))
    return label


@pytest.mark.parametrize(
    ("how", "message"),
    [
        ("unreadable image", "cannot read the image"),
        ("unparsable label", "invalid JSON"),
        ("too few points", "distinct points"),
        ("outside the image", "outside the 160x96 image"),
    ],
)
def test_bad_training_data_stops_with_the_file_named_or_is_skipped(small_set, tmp_path, capsys, how, message):
    bad = break_sample(small_set, how)
    assert main(train_args(small_set, tmp_path / "stopped")) == 2
    err = capsys.readouterr().err
    assert str(bad) in err
    assert message in err
    assert not (tmp_path / "stopped" / "last.pt").exists()

    assert main(train_args(small_set, tmp_path / "skipped", "--skip-bad")) == 0
    out = capsys.readouterr().out
    assert "training images: 5 (skipped 1 bad)" in out
    assert str(bad) in out


def test_a_folder_without_images_and_labels_is_refused(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(train_args(tmp_path / "empty", tmp_path / "out")) == 2
    assert "needs images/ and labels/" in capsys.readouterr().err


def test_unknown_training_setting_in_a_config_file_is_named(small_set, tmp_path, capsys):
    config = tmp_path / "train.toml"
    config.write_text('preset = "tiny"\nepochs = 1\nlearning_rate = 3\n')
    args = ["train", "--config", str(config), "--data", str(small_set), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "train.toml" in err
    assert "learning_rate" in err
    shutil.rmtree(tmp_path / "o", ignore_errors=True)


@pytest.mark.parametrize(("table", "message"), [
    ("zom = 0.5", "[augment]: unknown augmentation(s) ['zom']"),
    ("zoom = 1.5", "[augment] zoom = 1.5: the share of images zoomed, from 0 to 1"),
    ("zoom = 0.5\nzoom_range = [0.5, 2.0]", "[augment] zoom_range = [0.5, 2.0]: two factors, 1 <= first <= second"),
    ("zoom = 0.5\nzoom_range = [2.0, 1.5]", "[augment] zoom_range = [2.0, 1.5]"),
])
def test_a_bad_augmentation_in_a_config_file_is_refused_before_training(small_set, tmp_path, capsys, table,
                                                                         message):
    config = tmp_path / "train.toml"
    config.write_text(f'preset = "tiny"\nepochs = 1\n\n[augment]\n{table}\n')
    args = ["train", "--config", str(config), "--data", str(small_set), "--out", str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert f"{config}: {message}" in err
    assert not (tmp_path / "o").exists(), "nothing trained, nothing written"


def test_the_field_preset_trains_a_model_that_ships_under_25_mb(tmp_path):
    """More queries and pixels than the demo model, for fields of many narrow rows, within the shipping size."""
    from rowdetr.checkpoint import save_checkpoint
    from rowdetr.train import TRAIN_PRESETS

    config = TRAIN_PRESETS["field"].model_config()
    assert (config.input_width, config.input_height, config.num_queries) == (448, 256, 60)
    save_checkpoint(tmp_path / "field.pt", build_model(config), config, "field")
    assert (tmp_path / "field.pt").stat().st_size < 25 * 2**20
