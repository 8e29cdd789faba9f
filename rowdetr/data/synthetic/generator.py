"""`generate`: one seeded synthetic sample, image plus exact row ground truth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rowdetr.data.camera import PinholeCamera
from rowdetr.data.synthetic.presets import SynthPreset, draw_variant, get_preset
from rowdetr.data.synthetic.render import render, render_with_plant_mask
from rowdetr.data.synthetic.scene import (
    LookParams,
    SceneParams,
    sample_camera,
    sample_field_look,
    sample_look,
    sample_row_spacing,
    sample_scene,
)
from rowdetr.data.synthetic.truth import ground_truth_rows, row_vanishing_point

_MIN_SIDE = 16


@dataclass(frozen=True, eq=False)
class SyntheticSample:
    """A rendered field image and its rows.

    rows: each (n, 2) float64 pixels [x, y], n >= 8, ordered from the camera end (bottom of the
    image) to the far end, all inside [0, W-1] × [0, H-1]; rows listed left to right.
    vanishing_point: where the straight rows meet (image coordinates, possibly above the image): the
    projection of the rows' direction. The ground is always a plane (level or tilted), so straight
    rows have one on tilted ground too; None for curved rows.
    camera / scene / look: every drawn parameter, so tests and analyses can check geometry without
    looking at pixels.
    plant_mask: (H, W) bool, the pixels crop plants cover, when asked for (`generate(plant_mask=True)`).
    """

    image: np.ndarray  # (H, W, 3) uint8 RGB
    rows: list[np.ndarray]
    vanishing_point: tuple[float, float] | None
    straight: bool
    camera: PinholeCamera
    scene: SceneParams
    look: LookParams
    preset: str
    seed: int
    plant_mask: np.ndarray | None = None

    def rows_at_height(self, height_m: float) -> list[np.ndarray]:
        """The rows' lines `height_m` above their planting lines (`rows` are at 0 m): plants with height
        show their row there, which is the line a person labels."""
        return ground_truth_rows(self.camera, self.scene, height_m)


def sample_parameters(
    preset: str | SynthPreset, seed: int, size: tuple[int, int] = (640, 384)
) -> tuple[PinholeCamera, SceneParams, LookParams, np.random.Generator]:
    """The camera, scene and look of sample `seed`, and the random stream its rendering uses.

    All randomness comes from `np.random.default_rng(seed)`, split into independent streams for the
    scene, the look and the rendering: the ground truth depends only on the scene streams, so changing
    how images are drawn never changes a data set's labels. Cheap (no pixels): tests and analyses
    that need only geometry call this and `ground_truth_rows`.
    """
    spec = get_preset(preset)
    width, height = int(size[0]), int(size[1])
    if width < _MIN_SIDE or height < _MIN_SIDE:
        raise ValueError(f"image size must be at least {_MIN_SIDE}x{_MIN_SIDE}, got {width}x{height}")
    # The first three streams are those the first presets always drew from; the real-field options
    # draw from two more, so adding them changed none of those presets' images.
    scene_rng, look_rng, render_rng, layout_rng, field_look_rng = np.random.default_rng(seed).spawn(5)
    spec = draw_variant(spec, layout_rng)
    spacing = sample_row_spacing(spec, scene_rng)
    camera = sample_camera(spec, scene_rng, (width, height), spacing)
    scene = sample_scene(spec, scene_rng, camera, spacing, layout_rng)
    look = sample_field_look(spec, field_look_rng, sample_look(spec, look_rng))
    return camera, scene, look, render_rng


def generate(
    preset: str | SynthPreset, seed: int, size: tuple[int, int] = (640, 384), plant_mask: bool = False
) -> SyntheticSample:
    """Draw one sample; the same preset, seed and size always give the same image and rows.

    size is (width, height); any size from 16×16 up works (pixel-sized parameters scale with the
    width, so one seed at two sizes shows the same scene). plant_mask: also return which pixels crop
    plants cover (the image is the same either way).
    """
    camera, scene, look, render_rng = sample_parameters(preset, seed, size)
    if plant_mask:
        image, mask = render_with_plant_mask(camera, scene, look, render_rng)
    else:
        image, mask = render(camera, scene, look, render_rng), None
    return SyntheticSample(
        image=image,
        rows=ground_truth_rows(camera, scene),
        vanishing_point=row_vanishing_point(camera, scene),
        straight=scene.straight,
        camera=camera,
        scene=scene,
        look=look,
        preset=get_preset(preset).name,
        seed=int(seed),
        plant_mask=mask,
    )
