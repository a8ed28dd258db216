"""The kinds of environment ``reproduce_paper`` can build: each one's config, change and env types."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Dict


@dataclass(frozen=True)
class EnvFamily:
    """How to read a family's ``env`` / ``change`` YAML sections and make its env.

    ``config_type.from_dict`` / ``change_type.from_dict``: strict readers; ``make(config, change)``:
    the env (change None: nominal). Each env has ``layout``, ``act_dim``, ``dt``, ``change`` and
    ``reset(seed)`` / ``step(action)`` / ``close()``; each config a ``name``; each change ``at_step``,
    ``to_dict()`` and ``describe()``.
    """

    config_type: type
    change_type: type
    make: Callable[[Any, Any], Any]


def families() -> Dict[str, EnvFamily]:
    """Family name -> EnvFamily (imported here, so that naming one does not import the others' deps)."""
    from wm_monitor.envs.dmc import DmcChange, DmcEnv, DmcEnvConfig
    from wm_monitor.envs.lunar_lander import LanderConfig, LanderEnv, LanderPush

    return {"dmc": EnvFamily(DmcEnvConfig, DmcChange, DmcEnv),
            "lunarlander": EnvFamily(LanderConfig, LanderPush, LanderEnv)}
