"""Scripted experts, one per task: `make_expert(env, seed, touch=True)`."""
from __future__ import annotations

import importlib

EXPERTS = {"plug": "sim.experts.insertion:InsertionExpert", "usb": "sim.experts.insertion:InsertionExpert",
           "card": "sim.experts.card:CardExpert", "book": "sim.experts.book:BookExpert"}


def expert_class(task: str):
    """The expert class for a task; ValueError, naming what is missing, when there is none yet."""
    module, cls = EXPERTS[task].split(":")
    try:
        return getattr(importlib.import_module(module), cls)
    except ModuleNotFoundError as e:
        if e.name != module:
            raise
        raise ValueError(f"no scripted expert for task {task!r} yet ({module.replace('.', '/')}.py is missing)") from None


def make_expert(env, seed: int = 0, touch: bool = True, **params):
    """The expert for env's task. touch=False: same perception error, no contact feedback."""
    return expert_class(env.task.name)(env, seed=seed, touch=touch, **params)
