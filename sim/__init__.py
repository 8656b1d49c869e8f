"""Simulation: the xArm 7 workcell (world.py), its cameras, the environment API (env.py)."""


def __getattr__(name):
    # Lazy, so that `python -m sim.cameras` and `import sim.tasks` do not import the env first.
    if name == "make_env":
        from sim.env import make_env

        return make_env
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
