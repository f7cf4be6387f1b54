"""The fine-tuning methods of thesis Table 3.1: one registry that notebooks, the DAG and table-3.1 read."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Method:
    name: str
    label: str  # as the thesis names it
    klass: str  # baseline / sequential / fusion
    skill_input: str  # what is fed as z̃
    trained: str  # what fine-tuning trains
    pretrained: bool  # starts from the DIAYN snapshot
    # How the training loop picks the stored meta when acting:
    #   "none": no meta; "resample": one-hot ~ Uniform every skill_every steps and at episode start;
    #   "best": the fixed one-hot chosen by evaluating every skill on the task first.
    skill_schedule: str
    head: str  # which fusion head maps (obs, meta) to z̃: pass / uniform / learned / controller

    def meta_dim(self, skill_dim: int) -> int:
        return skill_dim if self.skill_schedule in ("resample", "best") else 0

    def make_head(self, obs_dim: int, skill_dim: int, hidden: int):
        from . import fusion  # torch stays out of the DAG generator's imports

        if self.head == "pass":
            return fusion.PassThrough(self.meta_dim(skill_dim))
        if self.head == "uniform":
            return fusion.UniformMix(skill_dim)
        if self.head == "learned":
            return fusion.LearnedMix(skill_dim)
        return fusion.Controller(obs_dim, skill_dim, hidden)


METHODS: dict[str, Method] = {m.name: m for m in [
    Method("ddpg", "DDPG (scratch)", "baseline", "none", "actor, critic", False, "none", "pass"),
    Method("urlb_diayn", "DIAYN (URLB)", "sequential",
           "one-hot z ~ Uniform, resampled every 50 steps and at episode start", "actor, critic",
           True, "resample", "pass"),
    Method("orig_diayn", "DIAYN (orig.)", "sequential",
           "one-hot z* fixed: the best skill on the task reward", "actor, critic", True, "best", "pass"),
    Method("same", "Same (ours)", "fusion", "(1/16)·1, fixed", "actor, critic", True, "none", "uniform"),
    Method("simple", "Simple (ours)", "fusion", "softmax(w), w init uniform", "w, actor, critic",
           True, "none", "learned"),
    Method("scratch_ctrl", "Scratch controller (ours)", "fusion", "softmax(g(s)), g new",
           "g, actor, critic", True, "none", "controller"),
    Method("diayn_ctrl", "DIAYN controller (ours)", "fusion",
           "softmax(g(s)), g initialised from q(z|s)", "g, actor, critic", True, "none", "controller"),
]}


def get_method(name: str) -> Method:
    """The named method, or a ValueError that lists the valid names."""
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; valid methods: {', '.join(METHODS)}") from None
