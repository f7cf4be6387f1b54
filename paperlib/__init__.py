"""paperlib: DIAYN skill fusion and contrastive state representations on URLB, in layers.

rl (the learning) < experiment (what a run is) < pipeline (runs as jobs and data) < reporting (figures and
verdicts) < commands (what make calls); a layer imports only those below it.
"""

import importlib
import os

# Headless rendering (skill filmstrips); also keeps dm_control from probing for an X display.
os.environ.setdefault("MUJOCO_GL", "egl")

# The names the notebooks import (`from paperlib import runs, plots`), each loaded when first asked for: the
# run notebooks' code is part of every run's fingerprint, so their imports stay as they were written.
NOTEBOOK_NAMES = {
    "runs": "paperlib.pipeline.runs",
    "plots": "paperlib.reporting.plots",
    "diagnostics": "paperlib.reporting.diagnostics",
    "report": "paperlib.reporting.report",
    "registry": "paperlib.reporting.registry",
}


def __getattr__(name):
    if name in NOTEBOOK_NAMES:
        return importlib.import_module(NOTEBOOK_NAMES[name])
    raise AttributeError(f"module 'paperlib' has no attribute {name!r}")
