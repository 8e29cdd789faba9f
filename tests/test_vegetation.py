"""The plant evidence's rule: which vegetation index a photo gets, and where its soil and plants lie on it."""

import numpy as np
import pytest

from rowdetr.data.synthetic import generate
from rowdetr.vegetation import INDEX_WEIGHTS, evidence_rule, plant_evidence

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
