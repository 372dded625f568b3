"""What a run may cost, checked before any work: seeds, memory and loop counts.

Every command and API call that allocates or loops in proportion to a user's number
estimates the cost first and refuses, naming the number and the limit, instead of
allocating gigabytes or hanging:

* **memory**: a single rollout call may hold at most :func:`memory_budget` bytes in its
  record and its per-run state (half of this machine's memory, or ``LSTMAC_MAX_BYTES``);
* **work**: a single batch may take at most :func:`step_budget` loop iterations, counting
  the simulation steps of every run and the inner loops of the components (deep MRAC's
  gradient steps, for instance): ``LSTMAC_MAX_STEPS``, default 10^9, about an hour of one
  core at the ANN loop's 2-4 us per step;
* **seeds**: an integer from 0 to :data:`MAX_SEED` (they become 64-bit signed integers and
  JAX PRNG keys).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from lstmac._errors import ConfigError

__all__ = ["MAX_SEED", "check_seed", "memory_budget", "step_budget", "check_bytes", "check_steps", "gib"]

#: The largest seed: seeds become 64-bit signed integers (NumPy) and JAX PRNG keys.
MAX_SEED = 2**63 - 1

#: The default of :func:`step_budget`.
DEFAULT_MAX_STEPS = 10**9


def check_seed(seed: Any, what: str = "a seed") -> int:
    """An integer seed in [0, 2^63 - 1], or a ConfigError naming what is wrong."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ConfigError(f"{what} must be an integer, got {seed!r}")
    if not 0 <= int(seed) <= MAX_SEED:
        raise ConfigError(f"{what} must be between 0 and 2^63 - 1, got {seed}")
    return int(seed)


def _env_number(name: str) -> float | None:
    env = os.environ.get(name)
    if not env:
        return None
    try:
        value = float(env)
    except ValueError:
        raise ConfigError(f"{name} must be a number, got {env!r}") from None
    if not value > 0:
        raise ConfigError(f"{name} must be positive, got {env!r}")
    return value


def memory_budget() -> int:
    """Bytes a single rollout call may hold: ``LSTMAC_MAX_BYTES``, else half of this machine's memory."""
    env = _env_number("LSTMAC_MAX_BYTES")
    if env is not None:
        return int(env)
    try:
        total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        total = 8 * 2**30
    return int(total // 2)


def step_budget() -> int:
    """Loop iterations a single batch may take: ``LSTMAC_MAX_STEPS``, else 10^9."""
    env = _env_number("LSTMAC_MAX_STEPS")
    return DEFAULT_MAX_STEPS if env is None else int(env)


def gib(n: float) -> str:
    """A byte count for a message: MiB below 128 MiB, GiB above."""
    return f"{n / 2**30:.3g} GiB" if n >= 2**27 else f"{n / 2**20:.3g} MiB"


def check_bytes(need: float, what: str, *, hint: str = "") -> None:
    """Refuse an allocation of ``need`` bytes above :func:`memory_budget`; ``what`` says what it is."""
    budget = memory_budget()
    if need > budget:
        raise ConfigError(
            f"{what} would need {gib(need)}, more than the {gib(budget)} allowed (half of this "
            f"machine's memory, or LSTMAC_MAX_BYTES)" + (f": {hint}" if hint else "")
        )


def check_steps(count: float, what: str, *, hint: str = "") -> None:
    """Refuse ``count`` loop iterations above :func:`step_budget`; ``what`` says what they are."""
    budget = step_budget()
    if count > budget:
        raise ConfigError(
            f"{what} = {count:.3g} loop iterations, more than the {budget:.3g} allowed in one batch "
            "(LSTMAC_MAX_STEPS)" + (f": {hint}" if hint else "")
        )
