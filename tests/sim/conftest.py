"""Shared tiny simulated episodes (64x48, 4 fps, ~21 frames) so the area's tests stay fast."""

import pytest


def _tiny_config(**kw):
    from contactflow.sim import SimConfig

    base = dict(embodiment="panda", objects=("cube_small",), width=64, height=48, fps=4.0,
                force_failure_mode="none", distractors=(0, 0))
    base.update(kw)
    return SimConfig(**base)


@pytest.fixture(scope="session")
def tiny_config():
    """Factory of small SimConfigs (keyword arguments override the defaults)."""
    return _tiny_config


@pytest.fixture(scope="session")
def panda_clean():
    from contactflow.sim import simulate_episode

    return simulate_episode(_tiny_config(), seed=0)


@pytest.fixture(scope="session")
def kuka_clean():
    from contactflow.sim import simulate_episode

    return simulate_episode(_tiny_config(embodiment="kuka_wsg50", objects=("lego",)), seed=1)
