"""Every numba kernel of the library, compiled (or loaded from numba's on-disk cache) before it is needed.

A kernel missing from the cache compiles on its first call, for seconds, holding the GIL meanwhile:
the server warms them all at start, so no labeler's first fit, save or pre-label waits for a compiler,
and `scripts/setup.sh` fills the cache once per checkout.
"""

from __future__ import annotations

from rowdetr import prior_kernels, refine_kernels, row_kernels


def warm_up() -> None:
    """The row fit's, refinement's (with the evidence rule's) and the field prior's kernels."""
    row_kernels.warm_up()
    refine_kernels.warm_up()
    prior_kernels.warm_up()


if __name__ == "__main__":
    warm_up()
    print("the row fit's, refinement's and the field prior's kernels are compiled and cached")
