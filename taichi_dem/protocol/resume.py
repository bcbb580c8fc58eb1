"""What a resumed run may change in its config (``taichi-dem run CONFIG --resume``).

A run continues from its last snapshot with the config it was started with. The CONFIG given on
resume must equal the stored one except in

* the sections in :data:`SAFE_SECTIONS`: ``[output]`` (snapshot and frame cadence, frame size,
  rendering) and ``[backend]`` (arch, threads, kernel), which change neither the physics nor the
  protocol (the trajectory stays that of the same equations; on the CPU backend the kernel and
  the thread count do not change it by a bit);
* the load program key in effect (``loading.pressure`` if the stored one is non-empty, else
  ``loading.P_star``), which may be *extended*: the stored values first, unchanged, then more.
  Appending load steps to a finished run continues it from its equilibrated last load step
  (more loading, or unloading with smaller values): the oedometer's real use.

Anything else is refused with every differing key before any compute. The run file records the
config the run continues with (and keeps the earlier ones: ``storage.writer``).
"""

from __future__ import annotations

from typing import Any

from taichi_dem.config import Config, ConfigError
from taichi_dem.storage.attrs import flatten

SAFE_SECTIONS = ("output", "backend")
PROGRAM_KEYS = ("loading.P_star", "loading.pressure")


def program_key(cfg: Config) -> str:
    """The dotted key of the load program in effect: loading.pressure if given, else P_star."""
    return "loading.pressure" if cfg.loading.pressure else "loading.P_star"


def _show(v: Any) -> str:
    return repr(list(v)) if isinstance(v, tuple) else repr(v)


def resume_config(stored: Config, given: Config, where: str) -> Config:
    """The config a resumed run continues with: ``given``, when it differs from ``stored`` only
    as the module docstring allows; otherwise ConfigError naming ``where`` (the run file), every
    differing key with both values, and what may change."""
    old, new = flatten(stored.to_dict()), flatten(given.to_dict())
    extendable = program_key(stored)
    bad = []
    for key, value in old.items():
        if new[key] == value or key.split(".")[0] in SAFE_SECTIONS:
            continue
        if key == extendable and len(new[key]) > len(value) and new[key][:len(value)] == value:
            continue
        bad.append(f"{key} = {_show(new[key])} (the run has {_show(value)})")
    if bad:
        raise ConfigError(
            f"cannot resume {where} with this config: it differs from the run's own in "
            + "; ".join(bad) + f". A resumed run may change only the [{'], ['.join(SAFE_SECTIONS)}] "
            f"keys and extend its load program {extendable} (its values first, more after); "
            "start a new run (--out elsewhere, or --overwrite) for anything else")
    return given
