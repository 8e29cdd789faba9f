"""All metrics of a data set in one typed report, as a table for people and JSON for pipelines."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from rowdetr.metrics.crda import CrdaResult, crda
from rowdetr.metrics.lpd import LpdResult, LpdRowdetrResult, lpd, lpd_rowdetr
from rowdetr.metrics.mpd import MpdResult, mpd
from rowdetr.metrics.rows import EvalImage
from rowdetr.metrics.tusimple import DetectionResult, TuSimpleResult, tusimple, tusimple_rowdetr


@dataclass(frozen=True)
class MetricsReport:
    images: int
    tusimple: TuSimpleResult
    tusimple_rowdetr: DetectionResult
    lpd: LpdResult
    lpd_rowdetr: LpdRowdetrResult
    mpd: MpdResult
    crda: CrdaResult

    def to_dict(self) -> dict:
        return asdict(self)

    def rows(self) -> list[tuple[str, str, float, str]]:
        """(metric, variant, value, better) lines of the table."""
        t, r = self.tusimple, self.tusimple_rowdetr
        return [
            ("tusimple", "f1", t.f1, "higher"),
            ("tusimple", "accuracy", t.accuracy, "higher"),
            ("tusimple", "fpr", t.fpr, "lower"),
            ("tusimple", "fnr", t.fnr, "lower"),
            ("tusimple_rowdetr", "f1", r.f1, "higher"),
            ("tusimple_rowdetr", "precision", r.precision, "higher"),
            ("tusimple_rowdetr", "recall", r.recall, "higher"),
            ("tusimple_rowdetr", "fpr", r.fpr, "lower"),
            ("tusimple_rowdetr", "fnr", r.fnr, "lower"),
            ("lpd", "px", self.lpd.lpd_px, "lower"),
            ("lpd", "fraction_of_width", self.lpd.lpd_fraction, "lower"),
            ("lpd_rowdetr", "value", self.lpd_rowdetr.lpd, "lower"),
            ("mpd", "value", self.mpd.mpd, "lower"),
            ("crda", "value", self.crda.crda, "higher"),
        ]

    def format_table(self) -> str:
        lines = [f"{'metric':<18} {'variant':<18} {'value':>10}  better", "-" * 56]
        lines += [f"{m:<18} {v:<18} {x:>10.4f}  {b}" for m, v, x, b in self.rows()]
        lines.append(f"images: {self.images}")
        return "\n".join(lines)


def evaluate(images: list[EvalImage], degree: int = 2) -> MetricsReport:
    return MetricsReport(
        images=len(images),
        tusimple=tusimple(images),
        tusimple_rowdetr=tusimple_rowdetr(images),
        lpd=lpd(images),
        lpd_rowdetr=lpd_rowdetr(images, degree),
        mpd=mpd(images, degree),
        crda=crda(images),
    )
