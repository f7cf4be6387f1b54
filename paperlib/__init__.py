"""paperlib: DIAYN skill fusion and contrastive state representations on URLB, as a small library."""

import os

# Headless rendering (skill filmstrips); also keeps dm_control from probing for an X display.
os.environ.setdefault("MUJOCO_GL", "egl")
