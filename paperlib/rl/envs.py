"""The 12 URLB tasks (walker, quadruped, jaco) as flat-obs dm_env environments with recomputable rewards."""

import collections
import functools

import dm_env
import mujoco
import numpy as np
from dm_control import composer, suite
from dm_control.entities import props
from dm_control.manipulation import reach
from dm_control.manipulation.shared import arenas, constants, observations, robots, workspaces
from dm_control.rl import control
from dm_control.suite import common, quadruped, walker
from dm_control.utils import rewards
from dm_env import specs

DOMAINS: tuple[str, ...] = ("walker", "quadruped", "jaco")

_TASK_NAMES = {
    "walker": ("walker_stand", "walker_walk", "walker_run", "walker_flip"),
    "quadruped": ("quadruped_walk", "quadruped_run", "quadruped_stand", "quadruped_jump"),
    "jaco": ("jaco_reach_top_left", "jaco_reach_top_right", "jaco_reach_bottom_left", "jaco_reach_bottom_right"),
}
TASKS: dict[str, str] = {t: d for d, names in _TASK_NAMES.items() for t in names}
PRETRAIN_TASK: dict[str, str] = {"walker": "walker_stand", "quadruped": "quadruped_walk", "jaco": "jaco_reach_top_left"}
EPISODE_LENGTH: dict[str, int] = {"walker": 1000, "quadruped": 1000, "jaco": 250}


def domain_of(task: str) -> str:
    """Domain of a task name; ValueError (listing the valid names) if unknown."""
    try:
        return TASKS[task]
    except KeyError:
        raise ValueError(f"unknown task {task!r}; valid tasks: {', '.join(TASKS)}") from None


# ----------------------------------------------------------------------------- walker

_WALKER_SPIN_SPEED = 5.0  # angular momentum above which the flip "move" term is 1 (URLB)


def walker_flip_reward(physics) -> float:
    """URLB walker flip: the suite's stand reward times a forward angular-momentum term."""
    standing = rewards.tolerance(
        physics.torso_height(), bounds=(walker._STAND_HEIGHT, float("inf")), margin=walker._STAND_HEIGHT / 2
    )
    upright = (1 + physics.torso_upright()) / 2
    stand_reward = (3 * standing + upright) / 4
    # subtree_angmom is filled lazily by MuJoCo; recompute it so the value is always current.
    mujoco.mj_subtreeVel(physics.model.ptr, physics.data.ptr)
    angmom = physics.named.data.subtree_angmom["torso"][1]
    move = rewards.tolerance(
        angmom,
        bounds=(_WALKER_SPIN_SPEED, float("inf")),
        margin=_WALKER_SPIN_SPEED,
        value_at_margin=0,
        sigmoid="linear",
    )
    return float(stand_reward * (5 * move + 1) / 6)


class _WalkerFlip(walker.PlanarWalker):
    """The suite's planar walker (same XML and episode init) with URLB's flip reward."""

    def get_reward(self, physics):
        return walker_flip_reward(physics)


def _make_walker(name: str, seed: int) -> control.Environment:
    if name != "flip":
        return suite.load("walker", name, task_kwargs={"random": seed})
    physics = walker.Physics.from_xml_string(*walker.get_model_and_assets())
    task = _WalkerFlip(move_speed=0, random=seed)
    return control.Environment(
        physics, task, time_limit=walker._DEFAULT_TIME_LIMIT, control_timestep=walker._CONTROL_TIMESTEP
    )


# -------------------------------------------------------------------------- quadruped

_QUADRUPED_JUMP_HEIGHT = 1.0  # centre-of-mass height above which the jump term is 1 (URLB)


def quadruped_stand_reward(physics) -> float:
    """URLB quadruped stand: the suite's upright reward alone, (1 + torso_zz) / 2."""
    return float(quadruped._upright_reward(physics))


def quadruped_jump_reward(physics) -> float:
    """URLB quadruped jump: upright reward times a linear centre-of-mass height term."""
    height = physics.named.data.sensordata["center_of_mass"][2]
    jump = rewards.tolerance(
        height,
        bounds=(_QUADRUPED_JUMP_HEIGHT, float("inf")),
        margin=_QUADRUPED_JUMP_HEIGHT,
        value_at_margin=0.5,
        sigmoid="linear",
    )
    return float(quadruped._upright_reward(physics) * jump)


class _QuadrupedStand(quadruped.Move):
    """The suite's Move task (random orientation drop init) with URLB's stand reward."""

    def get_reward(self, physics):
        return quadruped_stand_reward(physics)


class _QuadrupedJump(quadruped.Move):
    """The suite's Move task (random orientation drop init) with URLB's jump reward."""

    def get_reward(self, physics):
        return quadruped_jump_reward(physics)


def _make_quadruped(name: str, seed: int) -> control.Environment:
    if name in ("walk", "run"):
        return suite.load("quadruped", name, task_kwargs={"random": seed})
    task_cls = {"stand": _QuadrupedStand, "jump": _QuadrupedJump}[name]
    # Same arena as the suite's quadruped_walk (floor size = time limit * walk speed).
    xml = quadruped.make_model(floor_size=quadruped._DEFAULT_TIME_LIMIT * quadruped._WALK_SPEED)
    physics = quadruped.Physics.from_xml_string(xml, common.ASSETS)
    task = task_cls(desired_speed=quadruped._WALK_SPEED, random=seed)
    return control.Environment(
        physics, task, time_limit=quadruped._DEFAULT_TIME_LIMIT, control_timestep=quadruped._CONTROL_TIMESTEP
    )


# ------------------------------------------------------------------------------- jaco

_PROP_Z = 0.001  # keeps the prop off the table before it settles (as in dm_control's reach)
JACO_TARGETS: dict[str, tuple[float, float, float]] = {
    "top_left": (-0.09, 0.09, _PROP_Z),
    "top_right": (0.09, 0.09, _PROP_Z),
    "bottom_left": (-0.09, -0.09, _PROP_Z),
    "bottom_right": (0.09, -0.09, _PROP_Z),
}
_JACO_TCP_BOX = workspaces.BoundingBox(lower=(-0.1, -0.1, 0.2), upper=(0.1, 0.1, 0.4))
_JACO_TIME_LIMIT = 10.0  # seconds; 250 control steps of 0.04 s
_Workspace = collections.namedtuple("_Workspace", ["target_bbox", "tcp_bbox", "arm_offset"])


class JacoReach(reach.Reach):
    """dm_control's Duplo reach task with the target prop at one fixed position.

    A degenerate target box (lower == upper) makes the prop placer put the Duplo at
    `target` with a uniformly random z rotation; the reward is dm_control's
    tolerance(||tcp - prop||, bounds=(0, 0.05), margin=0.05) (gaussian). The prop is a
    free body, so its pose is part of the physics state.
    """

    def __init__(self, target, obs_settings=observations.PERFECT_FEATURES):
        box = workspaces.BoundingBox(lower=target, upper=target)
        prop = props.Duplo(
            observable_options=observations.make_options(obs_settings, observations.FREEPROP_OBSERVABLES)
        )
        super().__init__(
            arena=arenas.Standard(),
            arm=robots.make_arm(obs_settings=obs_settings),
            hand=robots.make_hand(obs_settings=obs_settings),
            prop=prop,
            obs_settings=obs_settings,
            workspace=_Workspace(box, _JACO_TCP_BOX, robots.ARM_OFFSET),
            control_timestep=constants.CONTROL_TIMESTEP,
        )


def _make_jaco(name: str, seed: int) -> composer.Environment:
    task = JacoReach(JACO_TARGETS[name.removeprefix("reach_")])
    # A few reset attempts so a rare failed IK / prop placement does not kill a long run.
    return composer.Environment(task, time_limit=_JACO_TIME_LIMIT, random_state=seed, max_reset_attempts=5)


# --------------------------------------------------------------------------- wrappers


class _Wrapper(dm_env.Environment):
    """Forwards everything to the wrapped environment."""

    def __init__(self, env):
        self._env = env

    def reset(self):
        return self._env.reset()

    def step(self, action):
        return self._env.step(action)

    def observation_spec(self):
        return self._env.observation_spec()

    def action_spec(self):
        return self._env.action_spec()

    def reward_spec(self):
        return self._env.reward_spec()

    def discount_spec(self):
        return self._env.discount_spec()

    @property
    def physics(self):
        return self._env.physics

    def close(self):
        self._env.close()


class ActionScale(_Wrapper):
    """Agent acts in [-1, 1]^d (float32); actions are clipped, then mapped to the env's bounds."""

    def __init__(self, env):
        super().__init__(env)
        spec = env.action_spec()
        self._low = np.broadcast_to(spec.minimum, spec.shape).astype(np.float64)
        self._high = np.broadcast_to(spec.maximum, spec.shape).astype(np.float64)
        self._spec = specs.BoundedArray(spec.shape, np.float32, -1.0, 1.0, name="action")

    def action_spec(self):
        return self._spec

    def step(self, action):
        a = np.clip(np.asarray(action, np.float64).reshape(self._spec.shape), -1.0, 1.0)
        return self._env.step(self._low + (a + 1.0) * 0.5 * (self._high - self._low))


class FlattenObs(_Wrapper):
    """Observation dict -> one float32 vector, entries concatenated in the spec's key order."""

    def __init__(self, env):
        super().__init__(env)
        obs_spec = env.observation_spec()
        self._keys = tuple(obs_spec.keys())
        dim = sum(int(np.prod(obs_spec[k].shape)) for k in self._keys)
        self._spec = specs.Array((dim,), np.float32, name="observation")

    def observation_spec(self):
        return self._spec

    def _flat(self, ts):
        obs = np.concatenate([np.asarray(ts.observation[k], np.float32).ravel() for k in self._keys])
        return ts._replace(observation=obs)

    def reset(self):
        return self._flat(self._env.reset())

    def step(self, action):
        return self._flat(self._env.step(action))


class TimeLimit(_Wrapper):
    """Ends episodes after exactly `length` steps (the underlying limits are time-based floats)."""

    def __init__(self, env, length):
        super().__init__(env)
        self._length = length
        self._t = 0
        self._needs_reset = True

    def reset(self):
        self._t, self._needs_reset = 0, False
        return self._env.reset()

    def step(self, action):
        if self._needs_reset:
            return self.reset()
        ts = self._env.step(action)
        self._t += 1
        if self._t >= self._length and not ts.last():
            ts = ts._replace(step_type=dm_env.StepType.LAST)
        self._needs_reset = ts.last()
        return ts


class TaskEnv(_Wrapper):
    """One of the 12 tasks: flat float32 obs, [-1, 1] actions, fixed length, recomputable reward."""

    def __init__(self, task: str, seed: int):
        self.task = task
        self.domain = domain_of(task)
        self.episode_length = EPISODE_LENGTH[self.domain]
        name = task[len(self.domain) + 1 :]
        maker = {"walker": _make_walker, "quadruped": _make_quadruped, "jaco": _make_jaco}[self.domain]
        self._base = maker(name, seed)
        super().__init__(TimeLimit(FlattenObs(ActionScale(self._base)), self.episode_length))
        self.obs_dim = int(self.observation_spec().shape[0])
        self.action_dim = int(self.action_spec().shape[0])
        self._scratch = None  # private physics copy used by reward_of_states

    @property
    def physics(self):
        return self._base.physics

    def _reward(self, physics) -> float:
        return float(self._base.task.get_reward(physics))

    def _random_state(self) -> np.random.RandomState:
        """The generator episodes draw their initial states from (suite task or composer env)."""
        return self._base.random_state if hasattr(self._base, "random_state") else self._base.task.random

    def get_rng_state(self):
        """Saved with checkpoints: with it, the next reset() is the one an uninterrupted run makes."""
        return self._random_state().get_state()

    def set_rng_state(self, state) -> None:
        self._random_state().set_state(state)

    def physics_state(self) -> np.ndarray:
        """float64 copy of physics.get_state() (qpos, qvel, act): enough to recompute the reward."""
        return np.array(self.physics.get_state(), dtype=np.float64)

    def reward_of_states(self, states: np.ndarray) -> np.ndarray:
        """Task reward at each stored physics state, float32 [N].

        Evaluated on a private copy of the physics (sharing the model), so the live
        episode is untouched: restoring via set_state alone would not restore the
        simulation time, solver warm-start or sensor buffers. The rewards only depend
        on position/velocity quantities, which set_state + forward recompute fully.
        """
        states = np.asarray(states, dtype=np.float64)
        if states.ndim == 1:
            states = states[None]
        # The composer env recompiles its physics on every reset: refresh a stale copy.
        if self._scratch is None or self._scratch.model.ptr is not self.physics.model.ptr:
            self._scratch = self.physics.copy(share_model=True)
        phys = self._scratch
        out = np.empty(len(states), np.float32)
        for i, s in enumerate(states):
            phys.set_state(s)
            phys.forward()
            out[i] = self._reward(phys)
        return out


def make_env(task: str, seed: int) -> TaskEnv:
    """Builds one of the 12 tasks, deterministic given `seed`."""
    return TaskEnv(task, seed)


@functools.cache
def dims(task: str) -> tuple[int, int]:
    """(observation size, action size) of a task."""
    env = make_env(task, 0)
    return env.obs_dim, env.action_dim
