"""The training loop and its entry points: schedules, eval rows, snapshots, and errors before work."""

import json
import re

import numpy as np
import pandas as pd
import pytest
import torch

from paperlib.experiment import training
from paperlib.experiment.profiles import get_profile
from paperlib.pipeline import outputs, paths, runs
from paperlib.rl.agents import DDPGAgent
from paperlib.rl.skills import FixedSkill, NoSkill, UniformOneHot, one_hot

TINY = get_profile("tiny")


def test_skill_resampled_every_50_steps_and_at_episode_start():
    s = UniformOneHot(16, 50, np.random.default_rng(0))
    metas = [s.episode_start()]
    for t in range(1, 200):
        metas.append(s.after_step(t))
    changes = [t for t in range(1, 200) if not np.array_equal(metas[t], metas[t - 1])]
    assert set(changes) <= {50, 100, 150} and len(changes) >= 2
    assert all(m.sum() == 1 and m.shape == (16,) for m in metas)
    draws = {int(s.episode_start().argmax()) for _ in range(200)}
    assert len(draws) == 16  # uniform over all skills
    fixed = FixedSkill(one_hot(3, 16))
    assert fixed.episode_start().argmax() == 3 and fixed.after_step(50).argmax() == 3
    assert NoSkill().episode_start().shape == (0,)


class _Recorder:
    """An `evaluate` agent and env in one: 120-step episodes (past two resample points), every meta recorded."""

    episode_length = 120

    def __init__(self):
        self.seen, self.t = [], 0

    def reset(self):
        self.t = 0
        return self._ts()

    def step(self, action):
        self.t += 1
        return self._ts()

    def _ts(self):
        import dm_env

        obs = np.zeros(3, np.float32)
        return dm_env.termination(0.0, obs) if self.t >= self.episode_length else dm_env.transition(0.0, obs)

    def act(self, obs, meta, explore):
        self.seen[-1].append(int(meta.argmax()))
        return np.zeros(1, np.float32)


def test_urlb_diayn_is_evaluated_as_urlb_does_one_skill_per_evaluation_held_throughout():
    from paperlib.experiment.methods import METHODS
    from paperlib.rl.rollouts import evaluate

    train, held = METHODS["urlb_diayn"].skill_choice.schedules(
        16, 50, np.random.default_rng(0), np.random.default_rng(1), best_skill=None
    )
    rec = _Recorder()
    for _ in range(20):
        rec.seen.append([])
        evaluate(rec, rec, held, episodes=3)
    assert all(len(e) == 3 * rec.episode_length for e in rec.seen)
    assert all(len(set(e)) == 1 for e in rec.seen), "one skill for every episode and step of an evaluation"
    assert len({e[0] for e in rec.seen}) >= 6, "each evaluation draws its own skill"
    # training keeps URLB's schedule: redrawn at episode start and every 50 steps
    rec.seen = [[]]
    evaluate(rec, rec, train, episodes=3)
    assert len(set(rec.seen[0])) > 3


def test_pretraining_writes_snapshots_eval_rows_and_diagnostics(tiny_build):
    p = get_profile("tiny")
    out = paths.pretrain_dir(tiny_build, "tiny", "walker", 0)
    for f in p.snapshot_frames:
        snap = torch.load(out / f"snapshot_{f}.pt", weights_only=False)
        assert snap["frame"] == f and snap["domain"] == "walker" and snap["obs_dim"] == 24
        assert {"actor", "critic", "discriminator", "agent_config"} <= set(snap)
    curve = pd.read_csv(out / "eval.csv")
    assert curve["frame"].tolist() == list(range(0, p.pretrain_frames + 1, p.eval_every))
    assert (
        curve[["phase", "task", "method", "profile"]].iloc[0] == ["pretrain", "walker_stand", "diayn", "tiny"]
    ).all()
    metrics = pd.read_csv(out / "metrics.csv")
    assert metrics["frame"].min() >= p.seed_frames  # no updates during the seed frames
    assert {"disc_acc", "intrinsic_reward", "critic_loss"} <= set(metrics.columns)
    assert json.loads((out / "run.json").read_text())["frames_per_second"] > 0


@pytest.mark.parametrize("method", ["ddpg", "urlb_diayn"])
def test_finetune_eval_curve(tiny_build, walker_snapshot, method):
    out = tiny_build / "ft" / method
    curve = runs.finetune("walker_run", method, 0, get_profile("tiny"), out, snapshot=walker_snapshot, progress=False)
    p = get_profile("tiny")
    assert curve["frame"].tolist() == list(range(0, p.finetune_frames + 1, p.eval_every))
    assert curve["episode_return"].between(0, 1000).all()
    # CSV keeps 17 significant digits; the parser may differ from the written float in the last bit
    pd.testing.assert_frame_equal(pd.read_csv(out / "eval.csv"), curve, check_exact=False, rtol=1e-12)


def test_same_seed_same_curve(tiny_build, walker_snapshot):
    a = runs.finetune(
        "walker_run",
        "urlb_diayn",
        3,
        get_profile("tiny"),
        tiny_build / "d1",
        snapshot=walker_snapshot,
        frames=600,
        progress=False,
    )
    b = runs.finetune(
        "walker_run",
        "urlb_diayn",
        3,
        get_profile("tiny"),
        tiny_build / "d2",
        snapshot=walker_snapshot,
        frames=600,
        progress=False,
    )
    assert a["episode_return"].tolist() == b["episode_return"].tolist()
    other = runs.finetune(
        "walker_run",
        "urlb_diayn",
        4,
        get_profile("tiny"),
        tiny_build / "d3",
        snapshot=walker_snapshot,
        frames=600,
        progress=False,
    )
    assert other["episode_return"].tolist() != a["episode_return"].tolist(), "another seed, another run"


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(task="walker_sprint"), "unknown task 'walker_sprint'.*walker_run"),
        (dict(method="diayn_plus"), "unknown method 'diayn_plus'.*urlb_diayn"),
        (dict(profile="huge"), "unknown profile 'huge'.*tiny, small, medium, paper"),
    ],
)
def test_bad_input_fails_before_any_work(tmp_path, kwargs, match):
    args = (
        dict(
            task="walker_run",
            method="urlb_diayn",
            seed=0,
            profile="tiny",
            out_dir=tmp_path / "out",
            snapshot=tmp_path / "none.pt",
        )
        | kwargs
    )
    with pytest.raises(ValueError, match=match):
        runs.finetune(**{**args, "profile": get_profile(args["profile"])})  # a profile is named at the edge
    assert not (tmp_path / "out").exists()


def test_unknown_domain(tmp_path):
    with pytest.raises(ValueError, match="unknown domain 'cheetah'.*walker, quadruped, jaco"):
        runs.pretrain("cheetah", 0, get_profile("tiny"), tmp_path)
    assert not tmp_path.joinpath("checkpoints").exists()


def test_snapshot_of_another_domain_is_refused(walker_snapshot, tmp_path):
    with pytest.raises(ValueError, match="domain 'walker'.*quadruped_walk.*'quadruped'"):
        runs.finetune("quadruped_walk", "same", 0, get_profile("tiny"), tmp_path / "out", snapshot=walker_snapshot)
    assert not (tmp_path / "out").exists()


def test_missing_snapshot_names_it_and_keeps_earlier_results(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "eval.csv").write_text("earlier results\n")
    with pytest.raises(FileNotFoundError, match="snapshot_1000.pt does not exist.*make pretrain-walker"):
        runs.finetune("walker_run", "same", 0, get_profile("tiny"), out, snapshot=tmp_path / "snapshot_1000.pt")
    assert (out / "eval.csv").read_text() == "earlier results\n"


def test_nan_loss_stops_with_a_clear_error(tiny_build, walker_snapshot, monkeypatch, tmp_path):
    def nan_update(self, batch):
        return {"critic_loss": torch.tensor(float("nan"))}

    monkeypatch.setattr(DDPGAgent, "update", nan_update)
    with pytest.raises(FloatingPointError, match="non-finite critic_loss"):
        runs.finetune(
            "walker_run", "same", 0, get_profile("tiny"), tmp_path / "nan", snapshot=walker_snapshot, progress=False
        )
    assert not (tmp_path / "nan" / "eval.csv").exists()


def test_skill_distinctness_measures_the_spread_of_the_skills_end_states():
    from paperlib.reporting import diagnostics

    qpos = np.zeros((2, 5, 2))
    qpos[1, -1] = [3.0, 4.0]  # skill 1 ends 5 away from skill 0
    metrics = pd.DataFrame(dict(frame=[10, 95, 100], disc_acc=[0.0, 0.5, 0.7]))
    d = diagnostics.skill_distinctness(dict(qpos=qpos, joint_names=["rootz", "rootx"]), metrics)
    assert d["spread_rootz"] == pytest.approx(1.5) and d["spread_rootx"] == pytest.approx(2.0)
    assert d["mean_pairwise_distance"] == pytest.approx(5.0)
    assert d["disc_acc_last_tenth"] == pytest.approx(0.6)


@pytest.mark.parametrize(
    "kwargs, says",
    [
        (
            dict(frames=-5),
            "frames must be a positive number of fine-tuning frames, or 0 for the profile's (1000 at tiny)",
        ),
        (
            dict(snapshot_frame=700),
            "profile 'tiny' has no snapshot at frame 700; its snapshots: 500, 1000 (or 0: the last)",
        ),
    ],
)
def test_bad_frame_numbers_are_refused_before_any_work_naming_the_valid_ones(kwargs, says):
    from paperlib.pipeline.runs import FinetuneRun

    with pytest.raises(ValueError, match=re.escape(says)):
        FinetuneRun.of("walker_run", "same", 0, "tiny", **kwargs)
    with pytest.raises(ValueError, match="starts from scratch: it loads no snapshot"):
        FinetuneRun.of("walker_run", "ddpg", 0, "tiny", snapshot_frame=500)
    run = FinetuneRun.of("walker_run", "same", 0, "tiny", snapshot_frame=500)
    assert "pretrain500" in str(run.folder("b", TINY)) and "500-frame snapshot" in run.name


def test_run_json_names_the_commit_the_run_started_from_and_the_machine_it_ran_on(tmp_path, monkeypatch):
    # HEAD may move while a run trains (a commit in the checkout it runs from): the record is of its start
    head = {"commit": "at-start"}
    monkeypatch.setattr(outputs, "code_version", lambda: dict(commit=head["commit"], dirty=False))
    evaluate = training.evaluate

    def evaluate_while_head_moves(*args, **kwargs):
        head["commit"] = "a later commit"
        return evaluate(*args, **kwargs)

    monkeypatch.setattr(training, "evaluate", evaluate_while_head_moves)
    runs.finetune("walker_run", "ddpg", 0, get_profile("tiny"), tmp_path, progress=False)
    info = json.loads((tmp_path / "run.json").read_text())
    assert info["code"] == dict(commit="at-start", dirty=False)
    # its numbers are bit-identical only on the same arithmetic: a comparison of runs says whether they shared it
    assert info["machines"] == [outputs.machine()] and info["machines"][0]["threads"] == torch.get_num_threads()


@pytest.mark.parametrize("kwargs", [dict(steps=0), dict(steps=2.5), dict(steps=10, frames_per_skill=-1)])
def test_skill_rollouts_refuse_a_bad_length_before_loading_anything(kwargs, tmp_path):
    from paperlib.reporting import diagnostics

    with pytest.raises(ValueError, match="positive whole number"):
        diagnostics.skill_rollouts(tmp_path / "no-snapshot.pt", **kwargs)
