"""Every metric the RowDetr paper and its peers report, each named by its variant.

- `tusimple`: the official TuSimple lane.py numbers (accuracy, FPR, FNR, F1 from the rates);
- `tusimple_rowdetr`: the paper's table (Hungarian matching, counts summed, F1 = 2PR/(P+R));
- `lpd` (pixels and fraction of W) and `lpd_rowdetr` (the reference code's variant);
- `mpd`: mean poly distance; `crda`: CRBD's crop row detection accuracy.

Nothing here imports torch, so `rowdetr eval` scores prediction files without loading the model.
Importing the metrics loads numpy and `rowdetr.geometry`'s compiled row fit (numba, which loads
scipy itself); scipy's Hungarian solver is imported when a matching is first computed.
"""

from rowdetr.metrics.crda import crda
from rowdetr.metrics.lpd import lpd, lpd_rowdetr
from rowdetr.metrics.mpd import mpd
from rowdetr.metrics.report import MetricsReport, evaluate
from rowdetr.metrics.rows import EvalImage, EvalRow, eval_image
from rowdetr.metrics.tusimple import tusimple, tusimple_rowdetr

__all__ = [
    "EvalImage",
    "EvalRow",
    "MetricsReport",
    "crda",
    "eval_image",
    "evaluate",
    "lpd",
    "lpd_rowdetr",
    "mpd",
    "tusimple",
    "tusimple_rowdetr",
]
