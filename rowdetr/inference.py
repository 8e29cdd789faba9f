"""Predict rows in images of any size with a trained checkpoint.

The model sees every image at its own input size (e.g. 320×192); its curves are in normalized
coordinates, which do not change under resizing, so the same coefficients describe the row in
the original image: only the sampled polyline is scaled to the original pixels.

A DETR-style model should not predict a row twice, but a small one sometimes does: rows whose
curve lies within `duplicate_distance` (PolyOptLoss, normalized units²) of a higher-scoring row
are dropped. 1e-4 is a mean distance of 1 % of the image, far closer than two crop rows.

Since the model only sees its input size, a large JPEG is decoded at 1/2, 1/4 or 1/8 scale (libjpeg
scales in the DCT, skipping most of the work) and then resized; its original size comes from the
frame header, so rows are still returned in the original pixels. `Predictor.prepare` does all of
that, off the model's thread if the caller wishes; `predict_batch` does it for what it is given.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch

from rowdetr.checkpoint import LoadedCheckpoint, load_checkpoint
from rowdetr.field_prior import PRIOR_VERSION, prior_selected
from rowdetr.geometry import RowCurve, clip_polyline
from rowdetr.losses import pairwise_poly_opt_loss
from rowdetr.model import RowDetr, RowDetrConfig, RowDetrOutput, normalize_images
from rowdetr.model.fusion import fuse_for_inference
from rowdetr.refine import RefineSettings, refine_curves
from rowdetr.vegetation import PlantEvidence, plant_evidence

ImageInput = np.ndarray | str | Path | bytes
DEFAULT_THRESHOLD = 0.5
DUPLICATE_DISTANCE = 1e-4
POLYLINE_STEP_PX = 10.0
JPEG_SOF_MARKERS = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}  # C4 DHT, C8 JPG, CC DAC are not frames
JPEG_STANDALONE_MARKERS = frozenset([0x01, *range(0xD0, 0xD8)])  # TEM and RSTn carry no length
REFINE_MIN_SIDE = 1024  # refinement reads a photo at full size up to this short side, reduced to it beyond
REFINE_VERSION = "refine2"  # appended to the model version of refined predictions (caches tell them apart)
FUSION_VERSION = "classical2"  # and this when they are merged with the classical detector's (`rowdetr.fusion`)
REDUCED_FLAGS = {2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4, 8: cv2.IMREAD_REDUCED_COLOR_8}


class ImageDecodeError(ValueError):
    """The bytes or file are not an image OpenCV can decode."""


@dataclass(frozen=True)
class ModelImage:
    """An image as the model takes it: pixels at the model's input size, and the size its rows are drawn in."""

    pixels: np.ndarray  # (input height, input width, 3) RGB uint8
    width: int  # of the original image as displayed (EXIF orientation applied)
    height: int
    evidence: PlantEvidence | None = None  # plant evidence near full size, when rows are to be refined


@dataclass(frozen=True)
class PredictedRow:
    coeffs: np.ndarray  # (2, k+1) normalized, highest power first
    score: float
    polyline: np.ndarray  # (n, 2) original-image pixels, camera end first, clipped to the image
    query: int  # which of the M queries produced it (links to the intermediates)
    evidence: float | None = None  # mean plant evidence along the row in [0, 1], when it was refined

    def curve(self, width: int, height: int) -> RowCurve:
        return RowCurve(coeffs=self.coeffs, width=width, height=height)


@dataclass(frozen=True)
class Intermediates:
    """One image's view into the network, numpy arrays; M queries, k degree, L levels.

    Curves are normalized (2, k+1); points are normalized (u, v) image coordinates.
    """

    encoder_curves: np.ndarray  # (M, 2, k+1) the top-M proposals, by rank
    encoder_scores: np.ndarray  # (M,)
    encoder_level: np.ndarray  # (M,) feature level of each proposal's token
    encoder_token_index: np.ndarray  # (M,)
    layer_curves: list[np.ndarray]  # per decoder layer (M, 2, k+1)
    layer_scores: list[np.ndarray]  # per decoder layer (M,)
    sampler_points: np.ndarray  # (M, S_p, 2) last layer's PolySampler points
    sampler_offsets: np.ndarray  # (M, S_p, N_p, 2)
    reference_points: np.ndarray  # (M, S_p * N_p, 2)
    attention_locations: np.ndarray  # (M, heads, L, P, 2) last decoder layer
    attention_weights: np.ndarray  # (M, heads, L, P)
    # The same per decoder layer (index 0 = first layer, [-1] = the fields above), for viewers that
    # step through the layers (rowdetr.inspect):
    layer_sampler_points: list[np.ndarray] = field(default_factory=list)  # (M, S_p, 2)
    layer_sampler_offsets: list[np.ndarray] = field(default_factory=list)  # (M, S_p, N_p, 2)
    layer_attention_locations: list[np.ndarray] = field(default_factory=list)  # (M, heads, L, P, 2)
    layer_attention_weights: list[np.ndarray] = field(default_factory=list)  # (M, heads, L, P)


@dataclass
class Prediction:
    width: int
    height: int
    model_version: str
    rows: list[PredictedRow] = field(default_factory=list)
    elapsed_ms: float = 0.0
    intermediates: Intermediates | None = None


def encode_image(image_rgb: np.ndarray, extension: str = ".png", quality: int = 92) -> bytes:
    """An RGB uint8 (H, W, 3) array as PNG or JPEG bytes: `decode_image`'s inverse.

    OpenCV encodes BGR; this is the one place that swaps, so no caller stores red and blue reversed.
    """
    params = [cv2.IMWRITE_JPEG_QUALITY, int(quality)] if extension.lower() in (".jpg", ".jpeg") else []
    ok, encoded = cv2.imencode(extension, cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise ValueError(f"OpenCV could not encode an image of shape {image_rgb.shape} as {extension}")
    return encoded.tobytes()


def decode_image(image: ImageInput) -> np.ndarray:
    """Any supported input → RGB uint8 (H, W, 3) at full size. Arrays are taken as RGB already."""
    if isinstance(image, np.ndarray):
        return _as_rgb(image)
    return _decode(image, _read(image), cv2.IMREAD_COLOR)


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) from a JPEG's frame header as stored (before EXIF orientation); None if there is none."""
    if not data.startswith(b"\xff\xd8"):
        return None
    pos = 2
    while pos + 4 <= len(data):
        if data[pos] != 0xFF:
            return None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte before a marker
            pos += 1
        elif marker in JPEG_STANDALONE_MARKERS:
            pos += 2
        elif marker in JPEG_SOF_MARKERS:
            if pos + 9 > len(data):
                return None
            return int.from_bytes(data[pos + 7:pos + 9], "big"), int.from_bytes(data[pos + 5:pos + 7], "big")
        elif marker in (0xDA, 0xD9):  # start of scan or end of image: no frame header came first
            return None
        else:
            pos += 2 + int.from_bytes(data[pos + 2:pos + 4], "big")
    return None


def reduction(width: int, height: int, min_side: int) -> int:
    """The largest JPEG scale denominator (8, 4, 2 or 1) that keeps both sides at least `min_side`.

    Both sides, whatever the model's aspect: EXIF orientation can swap them after decoding.
    """
    for denominator in (8, 4, 2):
        if math.ceil(min(width, height) / denominator) >= min_side:
            return denominator
    return 1


def decode_reduced(image: str | Path | bytes, min_side: int) -> tuple[np.ndarray, int, int]:
    """RGB pixels with both sides at least `min_side` (or the full image), and the original displayed (width, height).

    Only JPEG decodes at reduced scale; other formats are decoded in full.
    """
    data = _read(image)
    stored = jpeg_size(data)
    denominator = reduction(*stored, min_side) if stored else 1
    if denominator == 1:
        pixels = _decode(image, data, cv2.IMREAD_COLOR)
        return pixels, pixels.shape[1], pixels.shape[0]
    pixels = _decode(image, data, REDUCED_FLAGS[denominator])  # applies EXIF orientation like IMREAD_COLOR
    width, height = stored
    reduced = (math.ceil(width / denominator), math.ceil(height / denominator))  # libjpeg rounds sides up
    shape = (pixels.shape[1], pixels.shape[0])
    if shape == reduced:
        return pixels, width, height
    if shape == reduced[::-1]:  # EXIF rotated it a quarter turn
        return pixels, height, width
    # A decoder that scaled otherwise than the header says: the full decode is the truth.
    pixels = _decode(image, data, cv2.IMREAD_COLOR)
    return pixels, pixels.shape[1], pixels.shape[0]


def prepare_image(image: ImageInput | ModelImage, input_size: tuple[int, int], refine: bool = False) -> ModelImage:
    """Any input as the model takes it at `input_size` (width, height), decoded no larger than it needs.

    With `refine`, the photo is decoded at full size (reduced only beyond `REFINE_MIN_SIDE`) and its
    plant evidence kept, for `rowdetr.refine` to move the rows onto the plants in the photo's pixels.
    """
    if isinstance(image, ModelImage):
        return image
    width, height = input_size
    if isinstance(image, np.ndarray):
        pixels = _as_rgb(image)
        original_width, original_height = pixels.shape[1], pixels.shape[0]
    else:
        min_side = max(width, height, REFINE_MIN_SIDE) if refine else max(width, height)
        pixels, original_width, original_height = decode_reduced(image, min_side)
    evidence = plant_evidence(_short_side_at_most(pixels, REFINE_MIN_SIDE)) if refine else None
    if pixels.shape[:2] != (height, width):
        pixels = cv2.resize(pixels, (width, height), interpolation=cv2.INTER_AREA)
    return ModelImage(pixels=pixels, width=original_width, height=original_height, evidence=evidence)


def photo_evidence(image: str | Path | bytes) -> tuple[PlantEvidence, int, int]:
    """A photo's plant evidence at the resolution refinement reads it, and the photo's (width, height)."""
    pixels, width, height = decode_reduced(image, REFINE_MIN_SIDE)
    return plant_evidence(_short_side_at_most(pixels, REFINE_MIN_SIDE)), width, height


def _short_side_at_most(pixels: np.ndarray, side: int) -> np.ndarray:
    """The pixels resized (keeping the aspect) so the short side is at most `side`: a bound on the memory a
    prepared image holds, whatever the photo's size or format."""
    short = min(pixels.shape[:2])
    if short <= side:
        return pixels
    scale = side / short
    size = (max(round(pixels.shape[1] * scale), 1), max(round(pixels.shape[0] * scale), 1))
    return cv2.resize(pixels, size, interpolation=cv2.INTER_AREA)


def _read(image: str | Path | bytes) -> bytes:
    return image if isinstance(image, bytes) else Path(image).read_bytes()


def _decode(image: str | Path | bytes, data: bytes, flags: int) -> np.ndarray:
    decoded = cv2.imdecode(np.frombuffer(data, np.uint8), flags) if data else None
    if decoded is None:
        source = "the bytes" if isinstance(image, bytes) else str(image)
        raise ImageDecodeError(f"{source} are not a readable image")
    return cv2.cvtColor(decoded, cv2.COLOR_BGR2RGB)  # IMREAD_COLOR and its reduced kin: always 3 channels, BGR


def _as_rgb(array: np.ndarray) -> np.ndarray:
    if array.ndim == 2:
        array = np.repeat(array[..., None], 3, axis=2)
    if array.ndim != 3 or array.shape[2] not in (3, 4):
        raise ImageDecodeError(f"expected an (H, W, 3) RGB image, got shape {array.shape}")
    array = array[..., :3]
    if array.dtype != np.uint8:
        array = np.clip(array * (255.0 if array.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(array)


def _intermediates(output: RowDetrOutput, b: int) -> Intermediates:
    def np_(t: torch.Tensor) -> np.ndarray:
        return t[b].detach().float().cpu().numpy()

    return Intermediates(
        encoder_curves=np_(output.encoder_curves),
        encoder_scores=np_(output.encoder_logits.sigmoid()),
        encoder_level=np_(output.encoder_level).astype(np.int64),
        encoder_token_index=np_(output.encoder_token_index).astype(np.int64),
        layer_curves=[np_(c) for c in output.layer_curves],
        layer_scores=[np_(s.sigmoid()) for s in output.layer_logits],
        sampler_points=np_(output.sampler_points[-1]),
        sampler_offsets=np_(output.sampler_offsets[-1]),
        reference_points=np_(output.reference_points[-1]),
        attention_locations=np_(output.attention_locations[-1]),
        attention_weights=np_(output.attention_weights[-1]),
        layer_sampler_points=[np_(t) for t in output.sampler_points],
        layer_sampler_offsets=[np_(t) for t in output.sampler_offsets],
        layer_attention_locations=[np_(t) for t in output.attention_locations],
        layer_attention_weights=[np_(t) for t in output.attention_weights],
    )


def select_rows(
    curves: torch.Tensor, scores: torch.Tensor, threshold: float, duplicate_distance: float = DUPLICATE_DISTANCE
) -> list[int]:
    """Query indices scoring ≥ threshold, best first, without near-duplicate curves."""
    order = torch.argsort(scores, descending=True)
    order = order[scores[order] >= threshold]
    if len(order) == 0:
        return []
    distance = pairwise_poly_opt_loss(curves[order].float(), curves[order].float()).cpu().numpy()  # (n, n)
    kept: list[int] = []
    for i in range(len(order)):  # numpy, not tensor indexing: far cheaper per comparison
        if all(distance[i, j] >= duplicate_distance for j in kept):
            kept.append(i)
    return [int(order[i]) for i in kept]


def to_original_frame(curves: np.ndarray, input_size: tuple[int, int], original_size: tuple[int, int]
                      ) -> np.ndarray:
    """Curves normalized to the model's input (u = x_in / w) as curves normalized to the original image.

    Pixel centres sit at whole coordinates in both images (as cv2.resize and the data set's labels
    have it), so x_in maps back to (x_in + 1/2)·W/w − 1/2: a shift of the constant terms, which is a
    pixel or more on a photo many times the input's size.
    """
    (w, h), (width, height) = input_size, original_size
    shifted = curves.copy()
    shifted[..., 0, -1] += 0.5 / w - 0.5 / width
    shifted[..., 1, -1] += 0.5 / h - 0.5 / height
    return shifted


def row_polyline(coeffs: np.ndarray, width: int, height: int) -> np.ndarray | None:
    """A curve's polyline in the image's pixels, clipped to it; None where the whole curve lies outside."""
    curve = RowCurve(coeffs=np.asarray(coeffs, dtype=np.float64), width=width, height=height)
    polyline = clip_polyline(curve.resample_px(POLYLINE_STEP_PX), width, height)
    return polyline if polyline is not None and len(polyline) >= 2 else None


def rows_from_curves(
    curves: np.ndarray, scores: np.ndarray, queries: list[int], width: int, height: int,
    evidence: dict[int, float] | None = None,
) -> list[PredictedRow]:
    rows = []
    for q in queries:
        polyline = row_polyline(curves[q], width, height)
        if polyline is None:
            continue
        rows.append(PredictedRow(coeffs=curves[q].astype(np.float64), score=float(scores[q]), polyline=polyline,
                                 query=q, evidence=None if evidence is None else evidence.get(q)))
    return rows


def refine_selected(curves: np.ndarray, scores: np.ndarray, queries: list[int], image: ModelImage,
                    settings: RefineSettings | None = None) -> tuple[np.ndarray, dict[int, float]]:
    """The curves (M, 2, k+1) with the confident selected rows moved onto the plants, and their evidence.

    Only rows scoring at least `DEFAULT_THRESHOLD` are refined, and only they bound each other: a
    faint candidate beside a real row would otherwise pin it where the network put it.
    """
    if image.evidence is None:
        return curves, {}
    confident = [q for q in queries if scores[q] >= DEFAULT_THRESHOLD]
    refined = refine_curves(image.evidence, [curves[q] for q in confident], (image.width, image.height), settings)
    moved = curves.astype(np.float64, copy=True)
    for q, result in zip(confident, refined, strict=True):
        moved[q] = result.coeffs
    return moved, {q: result.evidence for q, result in zip(confident, refined, strict=True)}


class Predictor:
    """A loaded model that turns images into rows. Thread-compatible: one forward at a time.

    The network runs in torch here; a subclass that replaces `_forward` runs it elsewhere (ONNX Runtime,
    `rowdetr.onnx_predictor`) with the same preparation and post-processing around it.
    """

    runtime = "torch"  # what runs the network, as `/api/health` reports it

    def __init__(self, model: RowDetr, config: RowDetrConfig, model_version: str, device: str = "cpu",
                 refine: bool = False, field_prior: bool = False, with_classical: bool = False):
        self.model = model.to(device).eval()
        self._set_postprocess(config, model_version, refine, field_prior, with_classical)
        self.device = torch.device(device)

    def _set_postprocess(self, config: RowDetrConfig, model_version: str, refine: bool, field_prior: bool,
                         with_classical: bool = False) -> None:
        """What every runtime keeps beside its network: the input size, the version, the post-processes."""
        self.config = config
        self.network_version = model_version
        # move confident rows onto the plants of the photo (`rowdetr.refine`)
        self.refine = refine or field_prior or with_classical
        # then merge them with the classical detector's rows (`rowdetr.fusion`), and fill, extend and drop
        # them by their field's spacing law (`rowdetr.field_prior`); both read the plant evidence refinement
        # keeps, so they need `refine`
        self.with_classical = with_classical
        self.field_prior = field_prior

    @classmethod
    def from_checkpoint(cls, path: Path | str, device: str = "cpu", fuse: bool = True, refine: bool = False,
                        field_prior: bool = False, with_classical: bool = False) -> Predictor:
        """Load a checkpoint; `fuse` folds BatchNorm and RepVGG branches (same rows, less work)."""
        loaded: LoadedCheckpoint = load_checkpoint(path, device)
        model = fuse_for_inference(loaded.model) if fuse else loaded.model
        return cls(model, loaded.config, loaded.model_version, device, refine=refine, field_prior=field_prior,
                   with_classical=with_classical)

    @property
    def model_version(self) -> str:
        """The checkpoint's version, marked for each post-process that works on its rows."""
        version = f"{self.network_version}+{REFINE_VERSION}" if self.refine else self.network_version
        if self.with_classical:
            version = f"{version}+{FUSION_VERSION}"
        return f"{version}+{PRIOR_VERSION}" if self.field_prior else version

    @property
    def input_size(self) -> tuple[int, int]:
        return self.config.input_width, self.config.input_height

    def prepare(self, image: ImageInput | ModelImage) -> ModelImage:
        """An image decoded and resized for this model; safe on any thread, so the model's need not do it."""
        return prepare_image(image, self.input_size, refine=self.refine)

    def _to_tensor(self, images: list[ModelImage]) -> torch.Tensor:
        batch = torch.from_numpy(np.stack([img.pixels for img in images])).permute(0, 3, 1, 2)  # (B, 3, H, W) uint8
        return normalize_images(batch.to(self.device))

    def _forward(self, images: list[ModelImage], intermediates: bool
                 ) -> tuple[torch.Tensor, torch.Tensor, RowDetrOutput | None]:
        """The network on prepared images: curves (B, M, 2, k+1) and scores (B, M) as float32, and the whole
        output (which the intermediates are read from)."""
        output = self.model(self._to_tensor(images), return_intermediates=intermediates)
        return output.curves.float(), output.scores.float(), output

    @torch.inference_mode()
    def predict_batch(
        self,
        images: list[ImageInput | ModelImage],
        threshold: float = DEFAULT_THRESHOLD,
        intermediates: bool = False,
        batch_size: int = 8,
    ) -> list[Prediction]:
        """Predict many images, `batch_size` at a time; one `Prediction` per image, in order.

        Images already `prepare`d are taken as they are; the others are prepared here.
        """
        if self.field_prior and not self.refine:
            raise ValueError("field_prior needs refine: the field prior reads the plant evidence refinement keeps")
        results: list[Prediction] = []
        for start in range(0, len(images), batch_size):
            began = time.perf_counter()
            decoded = [self.prepare(img) for img in images[start : start + batch_size]]
            curves, scores, output = self._forward(decoded, intermediates)
            elapsed = (time.perf_counter() - began) * 1000 / len(decoded)
            curves_np, scores_np = curves.cpu().numpy(), scores.cpu().numpy()
            for b, image in enumerate(decoded):
                width, height = image.width, image.height
                queries = select_rows(curves[b], scores[b], threshold)
                original = to_original_frame(curves_np[b], self.input_size, (width, height))
                refined, evidence = refine_selected(original, scores_np[b], queries, image) if self.refine else (
                    original, None)
                row_scores = scores_np[b]
                if self.with_classical and image.evidence is not None:
                    from rowdetr.fusion import classical_selected  # rowdetr.classical builds on this module

                    refined, row_scores, queries, evidence = classical_selected(
                        refined, row_scores, queries, image.evidence, (width, height), evidence or {},
                        DEFAULT_THRESHOLD)
                if self.field_prior and image.evidence is not None:  # the confident rows, as refinement takes them
                    refined, row_scores, queries, evidence = prior_selected(
                        refined, row_scores, queries, image.evidence, (width, height), evidence or {},
                        DEFAULT_THRESHOLD)
                results.append(
                    Prediction(
                        width=width,
                        height=height,
                        model_version=self.model_version,
                        rows=rows_from_curves(refined, row_scores, queries, width, height, evidence),
                        elapsed_ms=elapsed,
                        intermediates=_intermediates(output, b) if intermediates else None,
                    )
                )
        return results

    def predict(self, image: ImageInput | ModelImage, threshold: float = DEFAULT_THRESHOLD, intermediates: bool = False
                ) -> Prediction:
        return self.predict_batch([image], threshold, intermediates, batch_size=1)[0]
