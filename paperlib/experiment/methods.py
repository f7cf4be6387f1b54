"""The fine-tuning methods of thesis Table 3.1: each one object that carries all that differs between methods."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from paperlib.rl import skills

# torch stays out of this module's imports (the DAG generator reads the registry): the heads are
# built by functions that import paperlib.rl.fusion when called.


def _source_digest(obj) -> str:
    """A digest of `obj`'s source and of the source of each function or class of its module that it names,
    and that those name, and so on: a helper's change (`urlb_start`, called by another start) changes the
    digest of every part that calls it."""
    import ast
    import hashlib
    import inspect
    import sys
    import textwrap

    module = vars(sys.modules[obj.__module__])
    seen, todo, sources = set(), [obj], []
    while todo:
        part = todo.pop()
        if id(part) in seen:
            continue
        seen.add(id(part))
        source = inspect.getsource(part)
        sources.append(source)
        named = sorted({n.id for n in ast.walk(ast.parse(textwrap.dedent(source))) if isinstance(n, ast.Name)})
        todo += [
            module[n]
            for n in reversed(named)
            if inspect.isfunction(module.get(n)) or inspect.isclass(module.get(n))
            if module[n].__module__ == obj.__module__
        ]
    return hashlib.sha256("\n".join(sources).encode()).hexdigest()[:12]


def _fusion():
    from paperlib.rl import fusion

    return fusion


# ---- how a run picks the meta it acts with (and stores in the replay buffer) ----------------------
@dataclass(frozen=True)
class WithoutSkill:
    """No meta: the head makes z̃ from nothing (DDPG) or from its own parameters (fusion)."""

    profile_settings = ()  # the profile's numbers this choice reads (part of its runs' fingerprints)

    def meta_dim(self, skill_dim: int) -> int:
        return 0

    def schedules(self, skill_dim, every, rng, eval_rng, best_skill):
        return skills.NoSkill(), skills.NoSkill()


@dataclass(frozen=True)
class ResampledSkill:
    """URLB's DIAYN fine-tuning: in training a uniform one-hot, redrawn every `skill_every` steps and at episode
    start; evaluated as URLB's finetune.py does, with one uniform skill per evaluation held for all its episodes."""

    profile_settings = ()  # skill_every is an agent setting, fingerprinted with the agent

    def meta_dim(self, skill_dim: int) -> int:
        return skill_dim

    def schedules(self, skill_dim, every, rng, eval_rng, best_skill):
        return skills.UniformOneHot(skill_dim, every, rng), skills.UniformOneHotPerEvaluation(skill_dim, eval_rng)


@dataclass(frozen=True)
class BestSkill:
    """Original DIAYN: the one-hot of the skill with the best task return, chosen once before training."""

    profile_settings = ("orig_diayn_select_episodes",)

    def meta_dim(self, skill_dim: int) -> int:
        return skill_dim

    def schedules(self, skill_dim, every, rng, eval_rng, best_skill):
        z = skills.one_hot(best_skill(), skill_dim)
        return skills.FixedSkill(z), skills.FixedSkill(z)


# ---- the skill heads (z̃ from obs and meta; see fusion.py) -----------------------------------------
def pass_through(obs_dim, skill_dim, hidden, meta_dim):
    return _fusion().PassThrough(meta_dim)


def uniform_mix(obs_dim, skill_dim, hidden, meta_dim):
    return _fusion().UniformMix(skill_dim)


def learned_mix(obs_dim, skill_dim, hidden, meta_dim):
    return _fusion().LearnedMix(skill_dim)


def controller(obs_dim, skill_dim, hidden, meta_dim):
    return _fusion().Controller(obs_dim, skill_dim, hidden)


# ---- which pretrained weights carry over --------------------------------------------------------
def urlb_start(agent, snap: dict) -> None:
    """As URLB: the pretrained actor and critic trunk carry over; the Q heads start fresh."""
    agent.actor.load_state_dict(snap["actor"])
    trunk = {k[len("trunk.") :]: v for k, v in snap["critic"].items() if k.startswith("trunk.")}
    agent.critic.trunk.load_state_dict(trunk)
    agent.critic_target.load_state_dict(agent.critic.state_dict())


def urlb_start_controller_from_discriminator(agent, snap: dict) -> None:
    """URLB's start, and the controller g initialised from DIAYN's discriminator q(z|s)."""
    urlb_start(agent, snap)
    agent.head.g.load_state_dict(snap["discriminator"])


@dataclass(frozen=True)
class Method:
    """One fine-tuning method: its names and descriptions, how it picks the skill, its head and its start."""

    name: str
    label: str  # as the thesis names it
    category: str  # baseline / sequential / fusion
    skill_input_description: str  # what is fed as z̃, in words (table 3.1)
    trained_description: str  # what fine-tuning trains, in words (table 3.1)
    skill_choice: WithoutSkill | ResampledSkill | BestSkill = WithoutSkill()
    head: Callable = pass_through  # (obs_dim, skill_dim, hidden, meta_dim) -> fusion.SkillHead
    start_from: Callable | None = None  # (agent, snapshot) -> None; None: trained from scratch

    @property
    def pretrained(self) -> bool:
        """Starts from the DIAYN snapshot."""
        return self.start_from is not None

    def meta_dim(self, skill_dim: int) -> int:
        return self.skill_choice.meta_dim(skill_dim)

    def make_head(self, obs_dim: int, skill_dim: int, hidden: int):
        return self.head(obs_dim, skill_dim, hidden, self.meta_dim(skill_dim))

    def definition(self) -> dict:
        """What defines the method's behaviour: its parts by name and source (its runs' fingerprints hold it)."""
        parts = dict(skill_choice=type(self.skill_choice), head=self.head, start_from=self.start_from)
        return dict(
            name=self.name,
            **{k: None if v is None else f"{v.__name__}:{_source_digest(v)}" for k, v in parts.items()},
            method_class=_source_digest(Method),
        )


METHODS: dict[str, Method] = {}


def register(method: Method) -> Method:
    """Add a method to the registry (the notebooks, the DAG, table 3.1 and the figures read it)."""
    if method.name in METHODS:
        raise ValueError(f"method {method.name!r} is already registered")
    METHODS[method.name] = method
    return method


for _m in [
    Method("ddpg", "DDPG (scratch)", "baseline", "none", "actor, critic"),
    Method(
        "urlb_diayn",
        "DIAYN (URLB)",
        "sequential",
        "one-hot z ~ Uniform, resampled every 50 steps and at episode start (evaluated as URLB: one z "
        "per evaluation, held for its episodes)",
        "actor, critic",
        skill_choice=ResampledSkill(),
        start_from=urlb_start,
    ),
    Method(
        "orig_diayn",
        "DIAYN (orig.)",
        "sequential",
        "one-hot z* fixed: the best skill on the task reward",
        "actor, critic",
        skill_choice=BestSkill(),
        start_from=urlb_start,
    ),
    Method("same", "Same", "fusion", "(1/16)·1, fixed", "actor, critic", head=uniform_mix, start_from=urlb_start),
    Method(
        "simple",
        "Simple",
        "fusion",
        "softmax(w), w init uniform",
        "w, actor, critic",
        head=learned_mix,
        start_from=urlb_start,
    ),
    Method(
        "scratch_ctrl",
        "Scratch controller",
        "fusion",
        "softmax(g(s)), g new",
        "g, actor, critic",
        head=controller,
        start_from=urlb_start,
    ),
    Method(
        "diayn_ctrl",
        "DIAYN controller",
        "fusion",
        "softmax(g(s)), g initialised from q(z|s)",
        "g, actor, critic",
        head=controller,
        start_from=urlb_start_controller_from_discriminator,
    ),
]:
    register(_m)


def get_method(name: str) -> Method:
    """The named method, or a ValueError that lists the valid names."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(METHODS)}") from None
