"""After a training run: the model file to register, and how it and its base did on the held-out images.

    python -m app.train_report RUN_DIR BASE_CHECKPOINT DATA_DIR OUT_CHECKPOINT

Run by app.training as a child process at the training's low priority, so the server's own process
never runs a forward pass beside its model thread. It exports the run's best checkpoint (prediction
weights only) to OUT_CHECKPOINT and writes RUN_DIR/report.json:
{"model_version": ..., "metrics": {"before": {...}, "after": {...}, "held_out_images": [...]}}, where
before is the base model and after the new one, both on the images the run held out (split.json).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rowdetr.checkpoint import load_checkpoint
from rowdetr.data.dataset import scan_dataset
from rowdetr.train import export_checkpoint, validate

THRESHOLD = 0.5  # what training validates at (TrainConfig.threshold)


def report(run_dir: Path, base: Path, data_dir: Path, out: Path) -> dict:
    best = run_dir / "best.pt" if (run_dir / "best.pt").exists() else run_dir / "last.pt"
    version = export_checkpoint(best, out)
    held_out = set(json.loads((run_dir / "split.json").read_text())["validation"])
    new = load_checkpoint(out)
    samples = [s for s in scan_dataset(data_dir, new.config.degree).samples if s.image_path.name in held_out]
    metrics = {"held_out_images": sorted(s.image_path.name for s in samples)}
    for key, path in (("before", base), ("after", out)):
        loaded = load_checkpoint(path)
        metrics[key] = validate(loaded.model, loaded.config, samples, THRESHOLD, "cpu")
    document = {"model_version": version, "metrics": metrics}
    (run_dir / "report.json").write_text(json.dumps(document, indent=1))
    return document


if __name__ == "__main__":
    run_dir, base, data_dir, out = (Path(arg) for arg in sys.argv[1:5])
    print(json.dumps(report(run_dir, base, data_dir, out)))
