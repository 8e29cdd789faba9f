"""`rowdetr predict --ray [ADDRESS]`: the same per-image JSON (and overlays) as `rowdetr predict`, from a Ray Data
pipeline that can spread over a cluster.

Sources (image files, folders, `.txt` lists of paths, videos) become one item per image or per video; they are
read and decoded and made the model's input (`prepare_image`), a pool of actors that each hold a predictor
runs the network, and this process writes the files. Ray Data streams: only the blocks in flight are in memory,
whatever the number of images, so a season of drives goes through at a fixed size.

Decoding runs in Ray tasks beside the actors where the cluster has CPUs the actors leave free, or the actors are
on GPUs; otherwise inside the actors' own processes, since handing a decoded image from one process to another
costs about as much CPU as decoding it (`RayOptions.decode`).

Resuming: `OUT/predicted.tsv` lists every image written and the model version that wrote it, one line each,
appended after the image's files are in place. A rerun skips an image whose JSON exists and whose last line names
the model version of this run, so a killed run loses at most the images in flight, and a run with another model
rewrites everything.

This module imports Ray; nothing else in the library does, so Ray stays an optional extra (`rowdetr[ray]`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import ray
from tqdm import tqdm

from rowdetr.data.labels import LabelFileError, labels_text, write_atomically
from rowdetr.inference import ImageDecodeError, ModelImage, decode_image, prepare_image
from rowdetr.inspect.frames import is_video, video_frames
from rowdetr.predict_files import collect_images, overlay_jpeg, prediction_labels
from rowdetr.predictors import TORCH, load_predictor
from rowdetr.vegetation import EvidenceRule, PlantEvidence

if TYPE_CHECKING:
    from rowdetr.predictors import RowPredictor

DONE_LOG = "predicted.tsv"  # in the output folder: "<image name>\t<model version>" per image written
LOCAL_CPUS = 2  # CPUs a local Ray (no ADDRESS) offers; the machine's other cores stay free for everything else
LOCAL_OBJECT_STORE_BYTES = 256 * 2**20  # enough for a few blocks of decoded images in flight
# Sources one decode task reads: enough that a task's start is small beside its work, few enough that the
# images of a task in flight take little memory.
ITEMS_PER_DECODE_TASK = 32


DECODE_AUTO, DECODE_IN_TASKS, DECODE_IN_ACTORS = "auto", "tasks", "actors"
DECODE_PLACES = (DECODE_AUTO, DECODE_IN_TASKS, DECODE_IN_ACTORS)


@dataclass(frozen=True)
class RayOptions:
    """Where and how wide the pipeline runs: `address` None starts a local Ray; `actors` predictors, each with
    `threads` CPU threads and `gpus` GPUs (0: on the CPU); `decode` in tasks, in the actors, or `auto`
    (`decode_in_actors`)."""

    address: str | None = None
    actors: int = 1
    threads: int = 1
    gpus: float = 0.0
    decode: str = DECODE_AUTO

    def __post_init__(self) -> None:
        if self.decode not in DECODE_PLACES:
            raise ValueError(f"decode: {self.decode!r} is none of {', '.join(DECODE_PLACES)}")


def decode_in_actors(options: RayOptions, cluster_cpus: float) -> bool:
    """Whether the actors decode their own images: asked for, or (`auto`) CPU actors that take every one of the
    cluster's `cluster_cpus` CPUs, so that decode tasks would only take turns with them."""
    if options.decode != DECODE_AUTO:
        return options.decode == DECODE_IN_ACTORS
    return not options.gpus and cluster_cpus <= options.actors * options.threads


def cluster_cpus(address: str | None) -> float:
    """The CPUs the pipeline's work shares: this machine's cores for a local Ray (whose logical CPUs `connect`
    sets one above the actors'), the cluster's CPUs when joining one."""
    if address:
        return float(ray.cluster_resources().get("CPU", 0.0))
    return float(len(os.sched_getaffinity(0)))


def connect(address: str | None, num_cpus: int = LOCAL_CPUS) -> None:
    """Join the Ray cluster at `address`, or start a local one (no dashboard, nothing listening beyond this host)."""
    if ray.is_initialized():
        return
    if address:
        ray.init(address=address, logging_level="WARNING")
    else:
        ray.init(num_cpus=num_cpus, include_dashboard=False, object_store_memory=LOCAL_OBJECT_STORE_BYTES,
                 logging_level="WARNING", _node_ip_address="127.0.0.1")


def preparer_of(predictor: RowPredictor) -> Callable[[np.ndarray], ModelImage]:
    """What makes the model's input from a decoded image, without the predictor's weights (which a decode task
    must not carry): the network's resize (and refinement's plant evidence), or the classical detector's own."""
    if hasattr(predictor, "input_size"):
        return functools.partial(prepare_image, input_size=predictor.input_size, refine=predictor.refine)
    return predictor.prepare  # the classical detector: weightless, cheap to ship


def done_images(out_dir: Path, model_version: str) -> set[str]:
    """The images a run of `model_version` has finished in `out_dir`: logged last by that version, JSON in place."""
    log = out_dir / DONE_LOG
    if not log.is_file():
        return set()
    last: dict[str, str] = {}
    for line in log.read_text(encoding="utf-8").splitlines():
        name, tab, version = line.partition("\t")
        if tab:  # a line cut short by a kill has no tab (or no version): as if never written
            last[name] = version
    return {name for name, version in last.items()
            if version == model_version and (out_dir / "labels" / f"{name}.json").is_file()}


def source_items(inputs: list[str], done: set[str]) -> list[dict[str, Any]]:
    """One item per image still to do, and one per video (its done frames to skip): the pipeline's input."""
    items: list[dict[str, Any]] = []
    for item in inputs:
        path = Path(item)
        if path.is_file() and is_video(path):
            prefix = f"{path.stem}_f"
            items.append({"path": str(path), "video": True,
                          "skip": sorted(name for name in done if name.startswith(prefix))})
            continue
        items += [{"path": str(image), "video": False, "skip": []}
                  for image in collect_images([item]) if image.stem not in done]
    return items


def decode_source(item: dict[str, Any], prepare: Callable[[np.ndarray], ModelImage], every: int, overlays: bool
                  ) -> Iterator[dict[str, Any]]:
    """A Ray task's work: an item's images decoded and prepared (a video's frames in order, one at a time), or
    why it cannot be read."""
    path = Path(item["path"])

    def row(name: str, image: np.ndarray | None, error: str = "") -> dict[str, Any]:
        return {"name": name, "path": str(path), "error": error,
                **model_image_columns(None if image is None else prepare(image)),
                "image": image if overlays else None}

    if not item["video"]:
        try:
            image = decode_image(path)
        except (OSError, ImageDecodeError) as error:
            yield row(path.stem, None, str(error))
            return
        yield row(path.stem, image)
        return
    skip = set(item["skip"])
    try:
        for frame in video_frames(path, every):
            if frame.name not in skip:
                yield row(frame.name, frame.image)
    except ValueError as error:  # OpenCV cannot open it
        yield row(path.stem, None, str(error))


def decode_sources(items: dict[str, np.ndarray], prepare: Callable[[np.ndarray], ModelImage], every: int,
                   overlays: bool, per_batch: int) -> Iterator[dict[str, np.ndarray]]:
    """`decode_source` over a batch of items, its images handed on `per_batch` at a time (a video's frames
    stream)."""
    rows: list[dict[str, Any]] = []
    for path, video, skip in zip(items["path"], items["video"], items["skip"], strict=True):
        for row in decode_source({"path": path, "video": bool(video), "skip": list(skip)}, prepare, every, overlays):
            rows.append(row)
            if len(rows) == per_batch:
                yield as_columns(rows)
                rows = []
    if rows:
        yield as_columns(rows)


def as_columns(rows: list[dict[str, Any]]) -> dict[str, np.ndarray]:
    """Rows as a batch: one object array per key, which holds images of any size (or none) side by side."""
    columns = {}
    for key in rows[0]:
        column = np.empty(len(rows), dtype=object)
        for i, row in enumerate(rows):
            column[i] = row[key]
        columns[key] = column
    return columns


NO_PIXELS = np.zeros((0, 0, 3), dtype=np.uint8)  # an image that could not be read: arrays keep one column type


def model_image_columns(model_image: ModelImage | None) -> dict[str, Any]:
    """A prepared image as columns Arrow holds natively (arrays, numbers, text), so Ray moves it between processes
    without pickling it."""
    if model_image is None:
        return {"pixels": NO_PIXELS, "width": 0, "height": 0, "evidence_pixels": NO_PIXELS, "evidence_rule": ""}
    evidence = model_image.evidence
    return {"pixels": model_image.pixels, "width": model_image.width, "height": model_image.height,
            "evidence_pixels": NO_PIXELS if evidence is None else evidence.pixels,
            "evidence_rule": "" if evidence is None else json.dumps(dataclasses.asdict(evidence.rule))}


def model_image_of(batch: dict[str, np.ndarray], i: int) -> ModelImage:
    """The prepared image in row `i` of a batch of `model_image_columns`."""
    rule = batch["evidence_rule"][i]
    evidence = PlantEvidence(batch["evidence_pixels"][i], EvidenceRule(**json.loads(rule))) if rule else None
    return ModelImage(pixels=batch["pixels"][i], width=int(batch["width"][i]), height=int(batch["height"][i]),
                      evidence=evidence)


class PredictorActor:
    """One predictor in Ray's actor pool: loaded once, then a batch of prepared images at a time."""

    def __init__(self, checkpoint: str | None, refine: bool, field_prior: bool, runtime: str, threads: int,
                 gpus: float, threshold: float, overlays: bool, with_classical: bool = False):
        import torch

        torch.set_num_threads(threads)
        cv2.setNumThreads(threads)  # decode, resize and refinement stay on the actor's CPUs, off its neighbours'
        if gpus > 0:
            from rowdetr.inference import Predictor
            from rowdetr.weights import default_checkpoint

            self.predictor: RowPredictor = Predictor.from_checkpoint(checkpoint or default_checkpoint(), device="cuda",
                                                                     refine=refine, field_prior=field_prior,
                                                                     with_classical=with_classical)
        else:
            self.predictor = load_predictor(checkpoint, refine=refine, field_prior=field_prior, runtime=runtime,
                                            threads=threads, with_classical=with_classical)
        self.threshold, self.overlays = threshold, overlays

    def __call__(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        names, errors = list(batch["name"]), list(batch["error"])
        good = [i for i, error in enumerate(errors) if not error]
        predictions = dict(zip(good, self.predictor.predict_batch([model_image_of(batch, i) for i in good],
                                                                  self.threshold, batch_size=max(1, len(good))),
                               strict=True))
        texts, overlays = [], []
        for i, name in enumerate(names):
            prediction = predictions.get(i)
            texts.append("" if prediction is None else labels_text(prediction_labels(name, prediction)))
            overlays.append(overlay_jpeg(batch["image"][i], prediction)
                            if self.overlays and prediction is not None else b"")
        return {"name": np.array(names, dtype=object), "path": batch["path"], "error": batch["error"],
                "labels": np.array(texts, dtype=object), "overlay": np.array(overlays, dtype=object)}


class DecodingPredictorActor(PredictorActor):
    """A predictor that decodes its own sources: a batch of items in, their images' results out a batch at a
    time, so that a video's frames stream through."""

    def __init__(self, decoding: dict[str, Any], batch_size: int, **predictor: Any):
        super().__init__(**predictor)
        self.decoding, self.batch_size = decoding, batch_size

    def __call__(self, items: dict[str, np.ndarray]) -> Iterator[dict[str, np.ndarray]]:
        for batch in decode_sources(items, per_batch=self.batch_size, **self.decoding):
            yield super().__call__(batch)


def predict_on_ray(
    inputs: list[str],
    out_dir: Path,
    options: RayOptions,
    checkpoint: str | None = None,
    threshold: float = 0.5,
    batch_size: int = 8,
    overlays: bool = True,
    refine: bool = True,
    field_prior: bool = False,
    runtime: str = TORCH,
    every: int = 1,
    with_classical: bool = False,
) -> tuple[int, int]:
    """Predict every image of `inputs` not already done by this model in `out_dir`; returns (written, skipped).

    The options mean what they mean for `rowdetr.predict_files.predict_files`; this process loads the model
    once too, for its version and input size, and `checkpoint` must be readable wherever an actor runs.
    """
    local = load_predictor(checkpoint, refine=refine, field_prior=field_prior, runtime=runtime,
                           with_classical=with_classical)
    version = local.model_version
    done = done_images(out_dir, version)
    items = source_items(inputs, done)
    if not items and not done:
        raise LabelFileError(Path(inputs[0]), "no images found")
    (out_dir / "labels").mkdir(parents=True, exist_ok=True)
    if overlays:
        (out_dir / "overlays").mkdir(parents=True, exist_ok=True)
    written = 0
    if items:
        connect(options.address, num_cpus=max(LOCAL_CPUS, options.actors * options.threads + 1))  # + a decode task
        context = ray.data.DataContext.get_current()
        context.enable_progress_bars = False  # the bar below counts images written, which is what a user waits for
        images = sum(not item["video"] for item in items)
        blocks = max(1, math.ceil(len(items) / ITEMS_PER_DECODE_TASK))
        sources = ray.data.from_items(items, override_num_blocks=blocks)
        decoding = {"prepare": preparer_of(local), "every": every, "overlays": overlays}
        actors = {"batch_size": batch_size, "num_cpus": options.threads, "num_gpus": options.gpus or None,
                  "compute": ray.data.ActorPoolStrategy(size=options.actors)}
        predictor = {"checkpoint": checkpoint, "refine": refine, "field_prior": field_prior, "runtime": runtime,
                     "threads": options.threads, "gpus": options.gpus, "threshold": threshold, "overlays": overlays,
                     "with_classical": with_classical}
        if decode_in_actors(options, cluster_cpus(options.address)):
            dataset = sources.map_batches(DecodingPredictorActor, **actors, fn_constructor_kwargs={
                "decoding": decoding, "batch_size": batch_size, **predictor})
        else:
            dataset = (sources.flat_map(decode_source, fn_kwargs=decoding)
                       .map_batches(PredictorActor, **actors, fn_constructor_kwargs=predictor))
        with (out_dir / DONE_LOG).open("a", encoding="utf-8") as log, \
                tqdm(total=images if images == len(items) else None, desc="predict (ray)", unit="img") as bar:
            for batch in dataset.iter_batches(batch_size=None, batch_format="numpy"):  # blocks as they come
                for name, path, error, labels, overlay in zip(batch["name"], batch["path"], batch["error"],
                                                              batch["labels"], batch["overlay"], strict=True):
                    if error:
                        raise LabelFileError(path, error)
                    write_atomically(out_dir / "labels" / f"{name}.json", labels)
                    if overlays:
                        write_atomically(out_dir / "overlays" / f"{name}.jpg", overlay)
                # logged once the block's files are in place, and in the kernel's hands: a killed run keeps it
                log.write("".join(f"{name}\t{version}\n" for name in batch["name"]))
                log.flush()
                written += len(batch["name"])
                bar.update(len(batch["name"]))
    print(f"{written} predictions ({version}, Ray), {len(done)} already done, in {out_dir}")
    return written, len(done)
