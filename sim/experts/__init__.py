"""Scripted experts, one per task: `make_expert(env, seed, touch=True)`."""
from __future__ import annotations

import importlib

EXPERTS = {"plug": "sim.experts.insertion:InsertionExpert", "usb": "sim.experts.insertion:InsertionExpert",
           "card": "sim.experts.card:CardExpert", "book": "sim.experts.book:BookExpert"}


def make_expert(env, seed: int = 0, touch: bool = True, **params):
    """The expert for env's task. touch=False: same perception error, no contact feedback."""
    module, cls = EXPERTS[env.task.name].split(":")
    return getattr(importlib.import_module(module), cls)(env, seed=seed, touch=touch, **params)
