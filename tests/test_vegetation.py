"""The plant evidence's rule: which vegetation index a photo gets, and where its soil and plants lie on it."""

import cv2
import numpy as np
import pytest

from rowdetr.data.synthetic import generate
from rowdetr.vegetation import INDEX_WEIGHTS, SELECTION_SIDE, _selection_copy, evidence_rule, plant_evidence

PLANT, SOIL = (20, 160, 30), (120, 100, 80)


def two_colours(plant_share: float, size: tuple[int, int] = (96, 64)) -> np.ndarray:
    """Soil with the top `plant_share` of its rows plant-green."""
    width, height = size
    image = np.empty((height, width, 3), dtype=np.uint8)
    image[:] = SOIL
    image[: round(plant_share * height)] = PLANT
    return image


@pytest.mark.parametrize("plant_share", [0.25, 0.5])
def test_two_colours_split_perfectly_at_their_levels(plant_share: float) -> None:
    rule = evidence_rule(two_colours(plant_share), index="exg")
    chromatic = lambda rgb: np.dot(INDEX_WEIGHTS["exg"], rgb) / sum(rgb)  # noqa: E731
    assert rule.separability == pytest.approx(1.0, abs=1e-6)  # all of the variance lies between the two
    assert rule.soil_level == pytest.approx(chromatic(SOIL), abs=1e-5)
    assert rule.plant_level == pytest.approx(chromatic(PLANT), abs=1e-5)
    strength = plant_evidence(two_colours(plant_share)).strength
    assert strength.max() == 1.0 and strength[-1].max() == 0.0  # plants sure, soil none


@pytest.mark.parametrize("preset", ["mixed", "heldout", "field"])
def test_each_photo_gets_the_index_that_separates_it_best(preset: str) -> None:
    for seed in range(3_000_000, 3_000_004):
        image = generate(preset, seed, (320, 192)).image
        chosen = evidence_rule(image)
        forced = {name: evidence_rule(image, index=name).separability for name in INDEX_WEIGHTS}
        assert chosen.index == max(forced, key=forced.get)
        assert chosen.separability == pytest.approx(forced[chosen.index])
        assert chosen.soil_level < chosen.plant_level


def test_an_unknown_index_is_refused_by_name() -> None:
    with pytest.raises(ValueError, match="unknown vegetation index 'ndvi'"):
        evidence_rule(two_colours(0.5), index="ndvi")


@pytest.mark.parametrize("size", [(1280, 720), (1283, 721), (2000, 1500)])
def test_a_photo_and_a_smaller_copy_of_it_get_the_same_rule(size: tuple[int, int]) -> None:
    """The rule is learnt on a copy `SELECTION_SIDE` px long, whatever the photo's size: a photo and its
    half-size copy are the same field, and get the same index and levels."""
    photo = generate("heldout", 3_000_002, size).image
    half = cv2.resize(photo, (size[0] // 2, size[1] // 2), interpolation=cv2.INTER_AREA)
    large, small = evidence_rule(photo), evidence_rule(half)
    assert large.index == small.index
    for level in ("separability", "soil_level", "plant_level", "soil_green"):
        assert getattr(large, level) == pytest.approx(getattr(small, level), abs=0.01), level
    copy = _selection_copy(photo)
    assert max(copy.shape[:2]) == SELECTION_SIDE
    assert copy.shape[1] / copy.shape[0] == pytest.approx(size[0] / size[1], rel=0.02)
    tiny = photo[:60, :100]
    assert _selection_copy(tiny) is tiny  # smaller than the copy: read as it is
