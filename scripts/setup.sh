#!/usr/bin/env bash
# Set up a development machine from nothing: a virtual environment with the CPU build of torch
# and the project (editable) with its test tools and Ray (the `ray` extra), then the system services the tests use
# (scripts/services.sh: PostgreSQL on 127.0.0.1, Chromium). Safe to run again: it only adds what is
# missing.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip

# torch first, pinned to the CPU wheel: the project's range (torch>=2.3) then installs nothing
# more, and no multi-GB CUDA build is pulled in. pip finds the local wheel via PIP_FIND_LINKS.
.venv/bin/python -m pip install --quiet "torch==2.13.0"
.venv/bin/python -m pip install --quiet -e ".[dev,ray]"

.venv/bin/python -c "import torch, numpy, cv2, scipy; print('torch', torch.__version__, '| numpy', numpy.__version__)"
# Compile the row fit's, refinement's and the field prior's kernels once into their on-disk cache, so that
# no test or server pays for it.
.venv/bin/python -m rowdetr.compiled

# Label Studio, for the tests that use RowDetr as its ML backend: in a venv of its own (.lsvenv), since it
# pins Django and dozens of libraries the project's venv must not share. Skipped when that version is there.
LABEL_STUDIO_VERSION=1.23.2
if [ "$(.lsvenv/bin/python -c 'import importlib.metadata as m; print(m.version("label-studio"))' 2>/dev/null)" \
     != "$LABEL_STUDIO_VERSION" ]; then
  "$PYTHON" -m venv .lsvenv
  .lsvenv/bin/python -m pip install --quiet "label-studio==$LABEL_STUDIO_VERSION"
fi
bash scripts/services.sh
echo "set-up done: activate with 'source .venv/bin/activate'"
