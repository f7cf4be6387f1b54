"""Shared fixtures: one tiny pretraining run that several tests fine-tune from."""

import os
import tempfile

import pytest
import torch

from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import paths, runs

# One torch thread: the tests' networks are tiny, and two threads collapse (5-200x slower) whenever
# another process holds a core, as the DAG tests' own runs do.
torch.set_num_threads(1)
# The tests' own results store, empty (make's RESULTS, here and in every make they start): the repository's
# committed runs are no test's input; a test that commits runs points PAPERLIB_RESULTS at a folder of its own.
os.environ["PAPERLIB_RESULTS"] = tempfile.mkdtemp(prefix="paperlib-test-results-")


@pytest.fixture(scope="session")
def tiny_build(tmp_path_factory):
    """A build folder holding a tiny walker pretraining run (seed 0)."""
    build = tmp_path_factory.mktemp("build")
    runs.pretrain("walker", 0, get_profile("tiny"), paths.pretrain_dir(build, "tiny", "walker", 0), progress=False)
    return build


@pytest.fixture(scope="session")
def walker_snapshot(tiny_build):
    from paperlib.experiment.profiles import get_profile

    return paths.snapshot_path(tiny_build, "tiny", "walker", 0, get_profile("tiny").pretrain_frames)
