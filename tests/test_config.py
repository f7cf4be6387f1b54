"""The profiles are well-formed data: what the DAG and the loop assume of every one of them."""

import pytest

from paperlib.config import PROFILES, get_profile


@pytest.mark.parametrize("name", list(PROFILES))
def test_every_profile_is_well_formed(name):
    p = PROFILES[name]
    assert p.name == name and p.seeds and len(set(p.seeds)) == len(p.seeds)
    assert p.pretrain_frames in p.snapshot_frames, "fine-tuning loads the snapshot at the end of pretraining"
    assert list(p.snapshot_frames) == sorted(set(p.snapshot_frames)) and max(p.snapshot_frames) <= p.pretrain_frames
    for frames in (p.finetune_frames, p.long_finetune_frames, p.pretrain_frames):
        assert p.seed_frames < frames and frames % p.eval_every == 0
    assert p.agent.batch_size <= p.seed_frames, "the first update needs a batch's worth of transitions"
    assert p.eval_episodes >= 1 and p.bootstrap_reps >= 1


def test_medium_is_urlbs_fine_tuning_protocol_with_the_small_networks():
    m, small = get_profile("medium"), get_profile("small")
    assert (m.finetune_frames, m.seed_frames, m.eval_every, m.eval_episodes) == (100_000, 4_000, 10_000, 10)
    assert m.agent == small.agent
    assert 100_000 in m.snapshot_frames and m.pretrain_frames >= 100_000
