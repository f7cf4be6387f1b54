"""Resuming a run: what its checkpoint holds, whether that checkpoint fits the run, and every state restored.

Checkpoints are taken at episode ends, before the reset: restoring every generator there makes the resumed
run draw exactly what the uninterrupted one would have."""

from __future__ import annotations

import torch

from paperlib.experiment.settings import differences
from paperlib.rl import checkpoint


def training_state(run, frame: int, elapsed: float, curve, logged, agent, replay, rng, eval_schedule, env, eval_env):
    """Everything a checkpoint holds: the loop's tables so far, the agent, the replay and every generator."""
    return dict(
        complete=True,
        frame=frame,
        elapsed=elapsed,
        curve=curve,
        logged=logged,
        fingerprint=run.fingerprint,
        info=run.info,
        agent=checkpoint.agent_state(agent),
        replay=replay.state_dict(),
        rng=checkpoint.rng_state(rng),
        eval_rng=checkpoint.rng_state(eval_schedule.rng),
        torch_rng=torch.get_rng_state(),
        env_rng=env.get_rng_state(),
        eval_env_rng=eval_env.get_rng_state(),
    )


def restore(state: dict, run, folder, agent, replay, rng, eval_schedule, env, eval_env):
    """Restore a checkpoint's `state` into the run's objects, after checking it was written for this very run
    (agent shapes, settings and code, pretraining snapshot); returns (curve, logged, frame, elapsed). A
    checkpoint that does not fit is refused, left as it is, with what differs and how to start afresh."""
    afresh = f"It is left as it is; delete {folder} to start this run afresh."
    where = f"{run.label}: the checkpoint in {folder} (frame {state['frame']})"
    try:
        checkpoint.load_agent_state(agent, state["agent"])
    except (RuntimeError, KeyError, ValueError) as e:  # other layer names or shapes
        raise RuntimeError(
            f"{where} does not fit this agent: it was written by another version of paperlib or another config "
            f"({type(e).__name__}: {' '.join(str(e).split())[:300]}). {afresh}"
        ) from e
    if run.fingerprint and state.get("fingerprint", {}).get("digest") != run.fingerprint["digest"]:
        then = state.get("fingerprint") or {}
        diff = differences(then.get("settings", {}), run.fingerprint["settings"])
        changed = [
            m
            for m, d in run.fingerprint["code"]["modules"].items()
            if then.get("code", {}).get("modules", {}).get(m) != d
        ]
        raise RuntimeError(
            f"{where} was written under other settings or code, and resuming would mix two versions in one "
            f"result. Settings: {'; '.join(diff) or 'the same'}. Code changed in: {', '.join(changed) or 'none'}. "
            f"{afresh}"
        )
    if state.get("info", {}).get("snapshot_sha256") != run.info.get("snapshot_sha256"):
        raise RuntimeError(
            f"{where} was trained from another pretraining snapshot than {run.info.get('snapshot')} is now (it "
            f"was made again since), and resuming would mix two in one result. {afresh}"
        )
    replay.load_state_dict(state["replay"])
    checkpoint.set_rng_state(rng, state["rng"])
    checkpoint.set_rng_state(eval_schedule.rng, state["eval_rng"])
    torch.set_rng_state(state["torch_rng"])
    env.set_rng_state(state["env_rng"])
    eval_env.set_rng_state(state["eval_env_rng"])
    run.info.update(state["info"])
    return state["curve"], state["logged"], state["frame"], state["elapsed"]
