#!/usr/bin/env bash
# Build the benchmark peers' own virtual environment (never a dependency of the product).
# usage: bench/setup_peers.sh [VENV_DIR]   (default /work/peers-venv)
# menpofit 0.7.1 runs on Python 3.11 with numpy 2 / scipy 1.17 given three shims, which
# bench/_peer_menpofit.py sets in its own process only.
set -euo pipefail
VENV=${1:-/work/peers-venv}
PY=${PYTHON:-python3.11}
if [ ! -x "$VENV/bin/python" ]; then
    "$PY" -m venv "$VENV"
fi
"$VENV/bin/pip" install -q --upgrade pip
"$VENV/bin/pip" install -q "menpofit==0.7.1" "menpo==0.11.1" "opencv-python-headless"
"$VENV/bin/python" - <<'PY'
import numpy as np, scipy.integrate
if not hasattr(scipy.integrate, "simps"):
    scipy.integrate.simps = scipy.integrate.simpson
for name, value in (("Inf", np.inf), ("alltrue", np.all)):
    if not hasattr(np, name):
        setattr(np, name, value)
import menpofit, menpo
print("menpofit", menpofit.__version__, "menpo", menpo.__version__, "numpy", np.__version__)
PY
