"""Tests for paperlib.rl.envs: the 12 URLB tasks, their wrappers and recomputable rewards."""

import dm_env
import mujoco
import numpy as np
import pytest

from paperlib.rl import envs

OBS_DIM = {"walker": 24, "quadruped": 78, "jaco": 55}
ACT_DIM = {"walker": 6, "quadruped": 12, "jaco": 9}
STATE_DIM = {"walker": 18, "quadruped": 57, "jaco": 31}
ALL_TASKS = list(envs.TASKS)


def _random_actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1, 1, size=(n, env.action_dim)).astype(np.float32)


def _state_with(env, edit):
    """A physics state made by editing a copy of the env's physics (the env itself untouched)."""
    p = env.physics.copy(share_model=True)
    edit(p)
    p.forward()
    return p.get_state()


# ------------------------------------------------------------------ registry / API


def test_registry():
    assert envs.DOMAINS == ("walker", "quadruped", "jaco")
    assert len(envs.TASKS) == 12
    assert {d: sum(v == d for v in envs.TASKS.values()) for d in envs.DOMAINS} == {
        "walker": 4,
        "quadruped": 4,
        "jaco": 4,
    }
    assert envs.PRETRAIN_TASK == {
        "walker": "walker_stand",
        "quadruped": "quadruped_walk",
        "jaco": "jaco_reach_top_left",
    }
    assert envs.EPISODE_LENGTH == {"walker": 1000, "quadruped": 1000, "jaco": 250}
    for task, domain in envs.TASKS.items():
        assert envs.domain_of(task) == domain and task.startswith(domain + "_")


def test_unknown_task_raises_listing_valid_names():
    with pytest.raises(ValueError) as err:
        envs.domain_of("walker_moonwalk")
    assert "walker_moonwalk" in str(err.value)
    assert all(t in str(err.value) for t in envs.TASKS)
    with pytest.raises(ValueError, match="unknown task 'cheetah_run'; valid tasks: walker_"):
        envs.make_env("cheetah_run", 0)


@pytest.mark.parametrize("task", ALL_TASKS)
def test_specs_and_full_episode(task):
    """Flat float32 obs, [-1, 1] float32 actions, exact episode length, auto-reset after LAST."""
    env = envs.make_env(task, seed=1)
    d = envs.domain_of(task)
    assert (env.task, env.domain) == (task, d)
    assert (env.obs_dim, env.action_dim, env.episode_length) == (OBS_DIM[d], ACT_DIM[d], envs.EPISODE_LENGTH[d])
    ospec, aspec = env.observation_spec(), env.action_spec()
    assert isinstance(ospec, dm_env.specs.Array) and ospec.shape == (OBS_DIM[d],)
    assert ospec.dtype == np.float32
    assert isinstance(aspec, dm_env.specs.BoundedArray) and aspec.shape == (ACT_DIM[d],)
    assert aspec.dtype == np.float32
    assert np.all(aspec.minimum == -1) and np.all(aspec.maximum == 1)

    ts = env.reset()
    assert ts.first()
    assert ts.observation.shape == (OBS_DIM[d],) and ts.observation.dtype == np.float32
    s = env.physics_state()
    assert s.dtype == np.float64 and s.shape == (STATE_DIM[d],)
    zero = np.zeros(env.action_dim, np.float32)
    n = 0
    while not ts.last():
        ts = env.step(zero)
        n += 1
        assert ts.observation.shape == (OBS_DIM[d],) and ts.observation.dtype == np.float32
        assert 0.0 <= ts.reward <= 1.0
    assert n == envs.EPISODE_LENGTH[d]
    assert ts.discount == 1.0  # time-limit truncation, not termination
    assert env.step(zero).first()


@pytest.mark.parametrize("task", ["walker_walk", "quadruped_run", "jaco_reach_top_right"])
def test_actions_rescaled_to_actuator_bounds(task):
    env = envs.make_env(task, seed=0)
    env.reset()
    lo, hi = env.physics.model.actuator_ctrlrange.T
    for a, expected in [(1.0, hi), (-1.0, lo), (0.0, (lo + hi) / 2), (7.0, hi)]:  # 7 is clipped
        env.step(np.full(env.action_dim, a, np.float32))
        np.testing.assert_allclose(env.physics.data.ctrl, expected, atol=1e-6)


# ------------------------------------------------------------------ rewards from states


@pytest.mark.parametrize("task", ALL_TASKS)
def test_reward_of_states_matches_step_rewards(task):
    env = envs.make_env(task, seed=3)
    env.reset()
    if envs.domain_of(task) == "jaco":
        # Drop the prop right next to the tool-centre point so the rewards are not all ~0.
        tcp = env.physics.bind(env._base.task.hand.tool_center_point).xpos.copy()
        adr = env.physics.model.jnt_qposadr[env.physics.model.jnt_type == mujoco.mjtJoint.mjJNT_FREE]
        env.physics.data.qpos[adr[0] : adr[0] + 3] = tcp + [0.03, 0.0, 0.0]
        env.physics.forward()
    rewards, states = [], []
    for a in _random_actions(env, 25, seed=4):
        ts = env.step(a)
        rewards.append(ts.reward)
        states.append(env.physics_state())
    got = env.reward_of_states(np.stack(states))
    assert got.dtype == np.float32 and got.shape == (25,)
    np.testing.assert_allclose(got, rewards, atol=1e-5, rtol=0)
    if envs.domain_of(task) == "jaco":
        assert max(rewards) > 0.05  # the check above was not vacuous


@pytest.mark.parametrize("task", ["walker_flip", "quadruped_jump", "jaco_reach_bottom_left"])
def test_reward_of_states_leaves_episode_untouched(task):
    a_env, b_env = envs.make_env(task, seed=5), envs.make_env(task, seed=5)
    ta, tb = a_env.reset(), b_env.reset()
    stored = []
    for i, act in enumerate(_random_actions(a_env, 30, seed=6)):
        ta, tb = a_env.step(act), b_env.step(act)
        stored.append(a_env.physics_state())
        if i % 7 == 0:  # interleave recomputations with the running episode of env A
            a_env.reward_of_states(np.stack(stored[::-1]))
        np.testing.assert_array_equal(ta.observation, tb.observation)
        assert ta.reward == tb.reward
    np.testing.assert_array_equal(a_env.physics_state(), b_env.physics_state())
    assert a_env.physics.data.time == b_env.physics.data.time


def test_walker_flip_reward_by_hand():
    env = envs.make_env("walker_flip", seed=0)
    env.reset()

    def pose(spin):
        def edit(p):
            p.data.qpos[:] = 0.0  # upright, torso at its default height 1.3 >= 1.2
            p.data.qvel[:] = 0.0
            p.named.data.qvel["rooty"] = spin

        return edit

    # Angular momentum about y is linear in the pitch rate; measure the factor.
    p = env.physics.copy(share_model=True)
    pose(1.0)(p)
    p.forward()
    mujoco.mj_subtreeVel(p.model.ptr, p.data.ptr)
    k = p.named.data.subtree_angmom["torso"][1]
    assert p.named.data.xpos["torso", "z"] >= 1.2 and k > 0

    states = np.stack([_state_with(env, pose(s)) for s in (0.0, 10.0 / k, 2.5 / k, -10.0 / k)])
    got = env.reward_of_states(states)
    # stand_reward = 1; move = 0, 1, 0.5, 0 (a backward spin earns nothing) -> (5 move + 1) / 6.
    np.testing.assert_allclose(got, [1 / 6, 1.0, 3.5 / 6, 1 / 6], atol=1e-6)


def test_quadruped_stand_reward_by_hand():
    env = envs.make_env("quadruped_stand", seed=0)
    env.reset()

    def orient(quat):
        def edit(p):
            p.named.data.qpos["root"][:3] = (0.0, 0.0, 1.0)
            p.named.data.qpos["root"][3:] = quat

        return edit

    c = np.cos(np.pi / 4)
    quats = [(1, 0, 0, 0), (0, 1, 0, 0), (c, c, 0, 0)]  # upright, upside down, on its side
    got = env.reward_of_states(np.stack([_state_with(env, orient(q)) for q in quats]))
    np.testing.assert_allclose(got, [1.0, 0.0, 0.5], atol=1e-6)  # (1 + torso_zz) / 2


def test_quadruped_jump_reward_by_hand():
    env = envs.make_env("quadruped_jump", seed=0)
    env.reset()
    p = env.physics.copy(share_model=True)
    p.named.data.qpos["root"][:] = (0, 0, 0, 1, 0, 0, 0)
    p.forward()
    offset = p.named.data.sensordata["center_of_mass"][2]  # com height at root z = 0

    def at(com_height, quat=(1, 0, 0, 0)):
        def edit(p):
            p.named.data.qpos["root"][:3] = (0.0, 0.0, com_height - offset)
            p.named.data.qpos["root"][3:] = quat

        return edit

    states = np.stack([_state_with(env, at(1.5)), _state_with(env, at(0.6)), _state_with(env, at(1.5, (0, 1, 0, 0)))])
    got = env.reward_of_states(states)
    # upright * tolerance: 1 above 1.0; linear to 0.5 at 0: at 0.6 -> 1 - 0.5 * 0.4 = 0.8.
    np.testing.assert_allclose(got, [1.0, 0.8, 0.0], atol=1e-6)


@pytest.mark.parametrize(
    "task,xy",
    [
        ("jaco_reach_top_left", (-0.09, 0.09)),
        ("jaco_reach_top_right", (0.09, 0.09)),
        ("jaco_reach_bottom_left", (-0.09, -0.09)),
        ("jaco_reach_bottom_right", (0.09, -0.09)),
    ],
)
def test_jaco_target_placement_and_reward_by_hand(task, xy):
    env = envs.make_env(task, seed=2)
    env.reset()
    phys, reach_task = env.physics, env._base.task
    prop_pos = phys.bind(reach_task._target).xpos
    np.testing.assert_allclose(prop_pos[:2], xy, atol=5e-3)  # settled at the fixed target
    tcp = phys.bind(reach_task.hand.tool_center_point).xpos.copy()
    assert np.all(np.abs(tcp[:2]) <= 0.1 + 1e-3) and 0.2 - 1e-3 <= tcp[2] <= 0.4 + 1e-3
    adr = phys.model.jnt_qposadr[phys.model.jnt_type == mujoco.mjtJoint.mjJNT_FREE][0]

    def prop_at(pos):
        def edit(p):
            p.data.qpos[adr : adr + 3] = pos

        return edit

    states = np.stack(
        [
            _state_with(env, prop_at(tcp)),  # on the tcp
            _state_with(env, prop_at(tcp + [0.03, 0, 0])),  # inside the 0.05 radius
            _state_with(env, prop_at(tcp + [0.1, 0, 0])),  # one margin outside
            _state_with(env, prop_at((0.5, 0.5, 0.0))),
        ]
    )  # far away
    got = env.reward_of_states(states)
    # gaussian tolerance: 1 within 0.05, value_at_margin 0.1 at distance 0.05 + 0.05.
    np.testing.assert_allclose(got, [1.0, 1.0, 0.1, 0.0], atol=1e-6)


def test_jaco_target_rotation_is_random():
    yaws = []
    for seed in range(3):
        env = envs.make_env("jaco_reach_top_left", seed=seed)
        env.reset()
        xmat = env.physics.bind(env._base.task._target).xmat.reshape(3, 3)
        yaws.append(np.arctan2(xmat[1, 0], xmat[0, 0]))
    assert np.ptp(yaws) > 1e-2


# ------------------------------------------------------------------ determinism


@pytest.mark.parametrize("task", ["walker_run", "quadruped_stand", "jaco_reach_top_left"])
def test_seed_determinism(task):
    def rollout(seed):
        env = envs.make_env(task, seed)
        obs = [env.reset().observation]
        for a in _random_actions(env, 20, seed=9):
            obs.append(env.step(a).observation)
        obs.append(env.reset().observation)  # the second episode is seeded too
        return np.stack(obs)

    first = rollout(11)
    np.testing.assert_array_equal(first, rollout(11))
    assert not np.array_equal(first[0], rollout(12)[0])


@pytest.mark.parametrize("task", ["walker_run", "quadruped_jump", "jaco_reach_top_left"])
def test_restored_rng_state_reproduces_the_next_reset(task):
    env = envs.make_env(task, 3)
    env.reset()
    saved = env.get_rng_state()
    first = env.reset().observation
    other = envs.make_env(task, 99)  # a different seed, then the saved state
    other.set_rng_state(saved)
    assert np.array_equal(other.reset().observation, first)
