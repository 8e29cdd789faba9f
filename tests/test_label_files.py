"""The reference per-image label file as `rowdetr predict`, `rowdetr synth` and the Ray pipeline write it."""

import json

import numpy as np

from rowdetr.data.labels import ImageLabels, RowLabel, labels_text, read_labels, write_labels


def some_labels() -> ImageLabels:
    rng = np.random.default_rng(0)
    rows = [RowLabel(points=rng.uniform(0, 640, (30, 2)), score=float(rng.uniform()),
                     coeffs=rng.normal(size=(2, 3)).astype(np.float32)) for _ in range(4)]
    rows.append(RowLabel(points=np.array([[1.0, 2.0], [3.0, 4.0]]), name="drawn"))
    return ImageLabels("field_7", 640, 384, rows)


def test_a_written_file_reads_back_as_the_rows_it_was_given(tmp_path):
    labels = some_labels()
    write_labels(tmp_path / "a.json", labels)
    back = read_labels(tmp_path / "a.json")
    assert (back.img_id, back.width, back.height) == ("field_7", 640, 384)
    assert [row.name for row in back.rows] == ["row"] * 4 + ["drawn"]
    for got, want in zip(back.rows, labels.rows, strict=True):
        assert np.abs(got.points - want.points).max() <= 5e-4  # pixels to a thousandth
        if want.coeffs is None:
            assert got.coeffs is None and got.score is None
        else:
            assert np.array_equal(got.coeffs, want.coeffs.astype(np.float64))  # the curve exactly
            assert abs(got.score - want.score) <= 5e-6


def test_each_row_of_a_file_is_one_line_so_a_diff_shows_which_rows_changed():
    labels = some_labels()
    lines = labels_text(labels).splitlines()
    assert len(lines) == 1 + len(labels.rows) + 1  # the image's header, a row a line, the closing bracket
    assert [json.loads(line.rstrip(","))["name"] for line in lines[1:-1]] == ["row"] * 4 + ["drawn"]
    moved = ImageLabels(labels.img_id, labels.width, labels.height,
                        [*labels.rows[:2], RowLabel(points=labels.rows[2].points + 1.0, score=labels.rows[2].score,
                                                    coeffs=labels.rows[2].coeffs), *labels.rows[3:]])
    changed = [i for i, (a, b) in enumerate(zip(lines, labels_text(moved).splitlines(), strict=True)) if a != b]
    assert changed == [3]


def test_an_image_without_rows_is_a_valid_file(tmp_path):
    write_labels(tmp_path / "empty.json", ImageLabels("bare_soil", 320, 192))
    assert read_labels(tmp_path / "empty.json").rows == []
