"""The profiles are well-formed data: what the DAG and the loop assume of every one of them."""

import pytest

from paperlib.experiment.profiles import PROFILES, get_profile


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


def test_a_bf16_profile_is_refused_on_a_cpu_that_only_emulates_bf16(tmp_path):
    from paperlib.experiment.profiles import get_profile
    from paperlib.rl import hardware

    paper, medium = get_profile("paper"), get_profile("medium")
    with pytest.raises(RuntimeError, match="profile 'paper' computes in bf16, which this CPU only emulates"):
        hardware.check_precision(paper, gpu=False, flags={"avx2", "fma"})
    hardware.check_precision(paper, gpu=False, flags={"avx2", "avx512_bf16"})  # native bf16: runs
    hardware.check_precision(paper, gpu=True, flags={"avx2"})  # a GPU: runs
    hardware.check_precision(medium, gpu=False, flags=set())  # fp32: runs anywhere
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 amx_bf16\n")
    assert hardware.cpu_flags(info) == {"fpu", "avx2", "amx_bf16"} and hardware.cpu_flags(tmp_path / "none") == set()


def test_a_run_in_bf16_on_such_a_cpu_is_refused_before_it_trains(tmp_path, monkeypatch):
    from paperlib.experiment.profiles import get_profile
    from paperlib.pipeline import paths, runs
    from paperlib.rl import hardware

    monkeypatch.setattr(hardware, "cpu_flags", lambda: {"avx2"})
    monkeypatch.setattr(hardware, "gpu_available", lambda: False)
    run = runs.PretrainRun("walker", 0)
    with pytest.raises(RuntimeError, match="only emulates"):
        run.execute(get_profile("paper"), tmp_path, progress=False)
    assert not paths.made_with_file(run.folder(tmp_path, get_profile("paper"))).exists()
    assert not list(run.folder(tmp_path, get_profile("paper")).glob("*.csv")), "nothing trained"
