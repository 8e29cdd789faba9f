"""The training signal: denoising loss terms, the schedule, the EMA, the checkpoint kept, export,
and duplicate removal at inference. Values are worked out by hand or by a plain computation
in the test, never read back from the code under test."""

from __future__ import annotations

import dataclasses
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from rowdetr.checkpoint import CheckpointError, read_checkpoint
from rowdetr.cli import main
from rowdetr.criterion import SetCriterion
from rowdetr.data.labels import ImageLabels, rows_from_polylines, write_labels
from rowdetr.data.synthetic import write_dataset
from rowdetr.inference import Predictor, select_rows
from rowdetr.model import RowDetrOutput, build_model, tiny_config
from rowdetr.model.denoising import DenoisingGenerator
from rowdetr.train import TRAIN_PRESETS, ModelEma, TrainConfig, is_better, lr_factor, train

torch.set_num_threads(2)

ALPHA, GAMMA = 0.25, 2.0  # the focal loss's constants (Lin et al.), as the criterion documents


def line(u0: float, u1: float) -> torch.Tensor:
    """A straight row from (u0, 0.95) at λ = 0 to (u1, 0.2) at λ = 1: (2, 3) coefficients."""
    return torch.tensor([[0.0, u1 - u0, u0], [0.0, 0.2 - 0.95, 0.95]])


def focal(logit: float, label: int) -> float:
    """Sigmoid focal loss of one query, written out."""
    p = 1.0 / (1.0 + math.exp(-logit))
    if label:
        return ALPHA * (1 - p) ** GAMMA * -math.log(p)
    return (1 - ALPHA) * p**GAMMA * -math.log(1 - p)


def mean_squared_distance(a: torch.Tensor, b: torch.Tensor, samples: int = 20001) -> float:
    """∫₀¹ |a(λ) − b(λ)|² dλ by the trapezoid rule on sampled points (not the Gram matrix)."""
    lam = torch.linspace(0.0, 1.0, samples, dtype=torch.float64)
    powers = torch.arange(a.shape[-1] - 1, -1, -1, dtype=torch.float64)
    basis = lam[:, None] ** powers  # (S, k+1)
    diff = (a.double() - b.double()) @ basis.T  # (2, S)
    return float(torch.trapezoid((diff**2).sum(0), lam))


# ----------------------------------------------------------------------------------------------
# Denoising: which DN query is supervised by which target, and the terms' values

# Three images: two rows, one row, none. With 2 groups, n = 2 positive slots and round(0.5 * 2) = 1
# negative slot, a group is 3 queries: [pos 0, pos 1, neg], so DN query g * 3 + j is slot j of group g.
DN_TARGETS = [torch.stack([line(0.2, 0.4), line(0.7, 0.6)]), line(0.5, 0.5)[None], torch.zeros(0, 2, 3)]
DN_POSITIVES = [[0, 1, 3, 4], [0, 3], []]  # image 1 has no second row: slots 1 and 4 are padding
DN_TARGET_OF = [[0, 1, 0, 1], [0, 0], []]
DN_NEGATIVES = [[2, 5], [1, 2, 4, 5], [0, 1, 2, 3, 4, 5]]


def dn_generator(noise: float) -> DenoisingGenerator:
    return DenoisingGenerator(tiny_config(dn_groups=2, dn_noise=noise, dn_negative_ratio=0.5))


def test_dn_positives_are_paired_with_the_target_they_were_noised_from():
    torch.manual_seed(0)
    dn = dn_generator(noise=0.02)(DN_TARGETS, num_queries=12)
    meta = dn.meta
    assert (meta.num_groups, meta.group_size, meta.num_dn_queries) == (2, 3, 6)
    assert [p.tolist() for p in meta.positive_index] == DN_POSITIVES
    assert [t.tolist() for t in meta.target_index] == DN_TARGET_OF
    assert [n.tolist() for n in meta.negative_index] == DN_NEGATIVES
    for b in range(2):
        for query, target in zip(DN_POSITIVES[b], DN_TARGET_OF[b], strict=True):
            distances = [mean_squared_distance(dn.curves[b, query], t) for t in DN_TARGETS[b]]
            assert int(np.argmin(distances)) == target, f"image {b}: DN query {query} lies nearest another row"
            assert distances[target] < 1e-3, f"image {b}: DN query {query} is not a slightly noised target"


def hand_output(dn_curves: list[torch.Tensor], dn_logits: list[torch.Tensor], with_dn: bool) -> RowDetrOutput:
    """Matching queries that sit exactly on the targets (so only their class term is non-zero), and
    the given DN layers with the generator's real bookkeeping."""
    torch.manual_seed(0)
    meta = dn_generator(noise=0.25)(DN_TARGETS, num_queries=4).meta
    far = line(0.02, 0.02)
    curves = torch.stack([torch.stack([*t, *[far] * (4 - len(t))]) for t in DN_TARGETS])  # (3, 4, 2, 3)
    logits = torch.tensor([[3.0, 3.0, -3.0, -3.0], [3.0, -3.0, -3.0, -3.0], [-3.0] * 4])
    return RowDetrOutput(
        curves=curves, logits=logits, layer_curves=[curves], layer_logits=[logits],
        encoder_curves=curves, encoder_logits=logits,
        encoder_token_index=torch.zeros(3, 4, dtype=torch.long), encoder_level=torch.zeros(3, 4, dtype=torch.long),
        image_size=(160, 96),
        dn_layer_curves=dn_curves if with_dn else None,
        dn_layer_logits=dn_logits if with_dn else None,
        dn_meta=meta if with_dn else None,
    )


def test_dn_terms_of_a_small_batch_equal_their_hand_computed_values():
    # Every DN query of layer i starts far off; each positive is its own target shifted right by
    # (i + 1) · d, with d = 0.01, 0.02, ... in the order of DN_POSITIVES. A constant shift s costs
    # ∫ s² dλ = s² of PolyOptLoss and |s| of endpoint L1; a wrong pairing would cost a whole row spacing.
    shifts = {(0, 0): 0.01, (0, 1): 0.02, (0, 3): 0.03, (0, 4): 0.04, (1, 0): 0.05, (1, 3): 0.06}
    dn_curves, dn_logits = [], []
    for layer in range(2):
        curves = line(0.05, 0.05).repeat(3, 6, 1, 1)
        for b in range(2):
            for query, target in zip(DN_POSITIVES[b], DN_TARGET_OF[b], strict=True):
                curves[b, query] = DN_TARGETS[b][target]
                curves[b, query, 0, -1] += (layer + 1) * shifts[(b, query)]
        dn_curves.append(curves)
        dn_logits.append(torch.linspace(-2.0, 2.0, 18).view(3, 6) * (1 - 0.5 * layer))
    loss = SetCriterion()(hand_output(dn_curves, dn_logits, with_dn=True), DN_TARGETS)

    normalizer = 3 * 2  # target rows in the batch × DN groups
    for layer in range(2):
        s = [(layer + 1) * v for v in shifts.values()]
        expected_poly = sum(x**2 for x in s) / normalizer
        expected_endpoint = sum(abs(x) for x in s) / normalizer
        logits = dn_logits[layer]
        expected_class = sum(
            focal(float(logits[b, q]), int(q in DN_POSITIVES[b])) for b in range(3) for q in range(6)
        ) / normalizer
        assert loss.terms[f"dn_{layer}/poly"] == pytest.approx(expected_poly, rel=1e-5)
        assert loss.terms[f"dn_{layer}/endpoint"] == pytest.approx(expected_endpoint, rel=1e-5)
        assert loss.terms[f"dn_{layer}/class"] == pytest.approx(expected_class, rel=1e-5)

    # ... and they are part of what is back-propagated, with the criterion's weights 5, 2, 1.
    without = SetCriterion()(hand_output(dn_curves, dn_logits, with_dn=False), DN_TARGETS)
    dn_total = sum(5 * loss.terms[f"dn_{i}/poly"] + 2 * loss.terms[f"dn_{i}/endpoint"]
                   + loss.terms[f"dn_{i}/class"] for i in range(2))
    assert loss.terms["total"] - without.terms["total"] == pytest.approx(dn_total, rel=1e-5)
    assert dn_total > 0.1


def test_the_models_dn_queries_are_trained_against_their_targets():
    """A real forward pass: each DN term equals a plain recomputation from the DN outputs, and the
    loss reaches the DN queries' own embedding (which only DN queries use)."""
    torch.manual_seed(0)
    config = tiny_config(dn_groups=2, dn_negative_ratio=0.5)
    model = build_model(config).train()
    targets = DN_TARGETS
    output = model(torch.randn(3, 3, config.input_height, config.input_width), targets=targets)
    loss = SetCriterion()(output, targets)
    assert [p.tolist() for p in output.dn_meta.positive_index] == DN_POSITIVES

    for layer, (curves, logits) in enumerate(zip(output.dn_layer_curves, output.dn_layer_logits, strict=True)):
        curves, logits = curves.detach(), logits.detach()
        pairs = [(b, q, t) for b in range(3) for q, t in zip(DN_POSITIVES[b], DN_TARGET_OF[b], strict=True)]
        poly = sum(mean_squared_distance(curves[b, q], targets[b][t]) for b, q, t in pairs) / 6
        endpoint = sum(float((curves[b, q, :, -1] - targets[b][t][:, -1]).abs().sum()) for b, q, t in pairs) / 6
        klass = sum(focal(float(logits[b, q]), int(q in DN_POSITIVES[b])) for b in range(3) for q in range(6)) / 6
        assert loss.terms[f"dn_{layer}/poly"] == pytest.approx(poly, rel=1e-4)
        assert loss.terms[f"dn_{layer}/endpoint"] == pytest.approx(endpoint, rel=1e-5)
        assert loss.terms[f"dn_{layer}/class"] == pytest.approx(klass, rel=1e-4)

    loss.total.backward()
    grad = model.denoising.embed.weight.grad
    assert grad is not None, "the DN queries' embedding got no gradient"
    assert grad.abs().sum() > 0


# ----------------------------------------------------------------------------------------------
# The learning-rate schedule and the EMA of the weights


def test_lr_factor_warms_up_linearly_then_follows_a_cosine_down_to_its_floor():
    config = TrainConfig(warmup_steps=4, min_lr_factor=0.05)
    total = 14  # 4 warm-up steps, then 10 cosine steps
    expected = {
        0: 0.25, 1: 0.5, 2: 0.75, 3: 1.0,  # (step + 1) / 4
        4: 1.0,  # cosine at progress 0
        6: 0.05 + 0.95 * (1 + 0.80901699) / 2,  # progress 0.2: cos 36° = 0.809017
        9: 0.05 + 0.95 * 0.5,  # progress 0.5: halfway down
        11: 0.05 + 0.95 * (1 - 0.58778525) / 2,  # progress 0.7: cos 126° = -0.587785
        14: 0.05, 40: 0.05,  # the floor, and it stays there past the planned end
    }
    for step, value in expected.items():
        assert lr_factor(step, total, config) == pytest.approx(value, abs=1e-7), f"step {step}"


def test_lr_factor_follows_the_time_budget_when_it_runs_out_before_the_steps():
    config = TrainConfig(warmup_steps=4, min_lr_factor=0.05)
    total = 1004  # a long plan that a short budget cuts off
    assert lr_factor(2, total, config, time_spent=0.9) == pytest.approx(0.75), "the warm-up counts steps"
    assert lr_factor(4, total, config, time_spent=0.5) == pytest.approx(0.05 + 0.95 * 0.5), "halfway through the time"
    assert lr_factor(4, total, config, time_spent=1.0) == pytest.approx(0.05), "the floor when the time is up"
    assert lr_factor(504, total, config, time_spent=0.1) == pytest.approx(0.05 + 0.95 * 0.5), "steps, when ahead"
    assert lr_factor(504, total, config) == lr_factor(504, total, config, time_spent=0.0), "no budget: steps alone"


def test_model_ema_follows_the_weights_with_its_warm_up_and_copies_counters():
    model = nn.Sequential(nn.Linear(2, 1), nn.BatchNorm1d(1))
    with torch.no_grad():
        model[0].weight.copy_(torch.tensor([[1.0, 2.0]]))
        model[0].bias.fill_(0.0)
    ema = ModelEma(model, decay=0.9, warmup_steps=2)
    assert not any(p.requires_grad for p in ema.module.parameters())

    steps = [([[3.0, 4.0]], 1.0), ([[5.0, -2.0]], -1.0), ([[0.0, 0.0]], 2.0)]
    weight, bias = np.array([[1.0, 2.0]]), 0.0
    for update, (new_weight, new_bias) in enumerate(steps, start=1):
        with torch.no_grad():
            model[0].weight.copy_(torch.tensor(new_weight))
            model[0].bias.fill_(new_bias)
        model.train()(torch.tensor([[1.0, 0.0], [0.0, 1.0]]))  # moves BatchNorm's statistics and counter
        ema.update(model)
        d = 0.9 * (1 - math.exp(-update / 2))  # 0.354, 0.569, 0.699: the decay ramps up to 0.9
        weight = d * weight + (1 - d) * np.array(new_weight)
        bias = d * bias + (1 - d) * new_bias
        np.testing.assert_allclose(ema.module[0].weight.numpy(), weight, rtol=1e-6, err_msg=f"update {update}")
        assert float(ema.module[0].bias) == pytest.approx(bias, rel=1e-6), f"update {update}"
        assert int(ema.module[1].num_batches_tracked) == update  # integer buffers are copied, not averaged
    # Far into training the decay is the configured one.
    ema.updates = 10_000
    before = ema.module[0].weight.clone()
    ema.update(model)
    np.testing.assert_allclose(ema.module[0].weight.numpy(), (0.9 * before).numpy(), rtol=1e-6)


# ----------------------------------------------------------------------------------------------
# Which checkpoint is kept, and what export keeps


def test_a_higher_f1_wins_then_a_lower_lpd_and_a_tie_keeps_the_earlier_checkpoint():
    first = {"tusimple_f1": 0.8, "lpd_fraction": 0.05}
    assert is_better(first, None)
    assert is_better({"tusimple_f1": 0.9, "lpd_fraction": 0.5}, first)
    assert not is_better({"tusimple_f1": 0.7, "lpd_fraction": 0.0}, first)
    assert is_better({"tusimple_f1": 0.8, "lpd_fraction": 0.04}, first)
    assert not is_better({"tusimple_f1": 0.8, "lpd_fraction": 0.06}, first)
    assert not is_better(dict(first), first)


def quiet(*_args) -> None:
    pass


@pytest.fixture(scope="module")
def two_epochs(tmp_path_factory) -> Path:
    """A tiny run whose first epoch is better than its second, by construction.

    The validation rows are what the freshly initialized model predicts (train() seeds and builds
    the same model), so after one small step it scores F1 > 0 on them; the second epoch, resumed,
    is validated at a threshold no score reaches, so it finds no row and scores F1 = 0.
    """
    root = tmp_path_factory.mktemp("two_epochs")
    write_dataset("easy", 4, 21, (160, 96), root / "data", progress=False, image_format="png")
    config = dataclasses.replace(TRAIN_PRESETS["tiny"], epochs=1, threshold=0.0)
    torch.manual_seed(config.seed)
    initial = Predictor(build_model(config.model_config()), config.model_config(), "initial")
    (root / "val" / "labels").mkdir(parents=True)
    shutil.copytree(root / "data" / "images", root / "val" / "images")
    for image in sorted((root / "val" / "images").iterdir()):
        predicted = initial.predict(str(image), threshold=0.0)
        rows = rows_from_polylines(r.polyline for r in predicted.rows if len(r.polyline) >= 3)
        write_labels(root / "val" / "labels" / f"{image.stem}.json",
                     ImageLabels(image.stem, predicted.width, predicted.height, rows))

    run = root / "run"
    train(config, root / "data", run, val_dir=root / "val", log=quiet)
    shutil.copy(run / "last.pt", root / "epoch1.pt")
    kept = train(dataclasses.replace(config, epochs=2, threshold=1.01), root / "data", run,
                 val_dir=root / "val", resume=run / "last.pt", log=quiet)
    assert kept == run / "best.pt"
    return root


def test_the_best_checkpoint_is_the_best_validated_epoch_not_the_last(two_epochs):
    history = read_checkpoint(two_epochs / "run" / "last.pt")["training"]["history"]
    assert history[0]["val"]["tusimple_f1"] > 0, "precondition: epoch 1 should find some of its own rows"
    assert history[1]["val"]["tusimple_f1"] == 0.0
    best = read_checkpoint(two_epochs / "run" / "best.pt")
    last = read_checkpoint(two_epochs / "run" / "last.pt")
    assert best["training"]["epoch"] == 1
    assert last["training"]["epoch"] == 2
    assert best["model_version"] == read_checkpoint(two_epochs / "epoch1.pt")["model_version"]
    assert best["model_version"] != last["model_version"]
    assert last["training"]["best"] == history[0]["val"]  # the resumed run still knows what to beat


def test_training_applies_the_schedule_to_every_parameter_group(two_epochs):
    tiny = TRAIN_PRESETS["tiny"]
    assert (tiny.lr, tiny.backbone_lr_factor, tiny.warmup_steps) == (4e-4, 0.1, 10)
    # The resumed run's second step (index 1) is still warming up: factor (1 + 1) / 10 = 0.2, so
    # 4e-4 · 0.2 for the encoder and decoder and a tenth of that for the backbone.
    groups = read_checkpoint(two_epochs / "run" / "last.pt")["training"]["optimizer"]["param_groups"]
    assert sorted({g["lr"] for g in groups}) == pytest.approx([8e-6, 8e-5], rel=1e-9)


def test_export_keeps_only_what_predicting_needs_and_predicts_the_same(two_epochs, tmp_path, capsys):
    source, exported = two_epochs / "run" / "last.pt", tmp_path / "model.pt"
    assert main(["export", str(source), str(exported)]) == 0
    assert str(exported) in capsys.readouterr().out
    payload = read_checkpoint(exported)
    assert "training" not in payload
    assert exported.stat().st_size < source.stat().st_size / 2  # no optimizer state, no history

    original, stripped = Predictor.from_checkpoint(source), Predictor.from_checkpoint(exported)
    assert stripped.model_version == original.model_version
    images = sorted(str(p) for p in (two_epochs / "data" / "images").iterdir())
    for a, b in zip(original.predict_batch(images, threshold=0.0), stripped.predict_batch(images, threshold=0.0),
                    strict=True):
        assert len(a.rows) == len(b.rows) > 0
        for row_a, row_b in zip(a.rows, b.rows, strict=True):
            assert row_a.query == row_b.query and row_a.score == row_b.score
            np.testing.assert_array_equal(row_a.coeffs, row_b.coeffs)

    with pytest.raises(CheckpointError, match="no training state"):
        train(dataclasses.replace(TRAIN_PRESETS["tiny"], epochs=2), two_epochs / "data", tmp_path / "again",
              resume=exported, log=quiet)


# ----------------------------------------------------------------------------------------------
# Duplicate removal at inference


def scores_of(*values: float) -> torch.Tensor:
    return torch.tensor(values)


@pytest.mark.parametrize(("shift", "rows"), [(0.005, 1), (0.009, 1), (0.011, 2), (0.05, 2)])
def test_near_identical_queries_give_one_row_and_distinct_ones_two(shift, rows):
    # Shifted sideways by s, a row is s² away (PolyOptLoss): the duplicate distance 1e-4 is s = 1 % of the width.
    curves = torch.stack([line(0.3, 0.4), line(0.3 + shift, 0.4 + shift)])
    assert select_rows(curves, scores_of(0.9, 0.8), threshold=0.5) == [0, 1][:rows]
    assert select_rows(curves, scores_of(0.7, 0.95), threshold=0.5) == [1, 0][:rows]  # the better one stays


def test_duplicates_are_judged_against_kept_rows_only_and_below_threshold_is_dropped():
    # Query 1 duplicates query 0; query 2 is a different row; query 3 duplicates 2 but scores below the threshold.
    curves = torch.stack([line(0.3, 0.4), line(0.302, 0.4), line(0.6, 0.55), line(0.6, 0.551)])
    assert select_rows(curves, scores_of(0.9, 0.85, 0.6, 0.3), threshold=0.5) == [0, 2]
    assert select_rows(curves, scores_of(0.9, 0.85, 0.6, 0.3), threshold=0.2) == [0, 2]
    assert select_rows(curves, scores_of(0.9, 0.85, 0.6, 0.3), threshold=0.95) == []
