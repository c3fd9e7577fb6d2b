"""Environment facts shared by training, dataset building and reading.

D4RL reports scores normalised between a random and an expert policy; the constants are D4RL's
own (`d4rl/infos.py`) so that numbers produced here compare with the literature.
"""

from __future__ import annotations

# (random score, expert score) per environment family, from D4RL's infos.py.
D4RL_REF_SCORES: dict[str, tuple[float, float]] = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
}

# D4RL-medium-like target levels (normalised score) used to pick the `medium` snapshot while the
# final expert score is not known yet.
MEDIUM_TARGETS: dict[str, float] = {"halfcheetah": 40.0, "hopper": 50.0, "walker2d": 65.0}

SUPPORTED_ENVS = ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")


class UnknownEnvError(ValueError):
    """Raised when an environment id has no D4RL reference scores."""


def family(env_id: str) -> str:
    """Map a Gymnasium id (`Hopper-v5`) to its D4RL family name (`hopper`)."""
    name = env_id.split("-")[0].lower()
    if name not in D4RL_REF_SCORES:
        raise UnknownEnvError(
            f"environment {env_id!r} has no D4RL reference scores; supported: {SUPPORTED_ENVS}"
        )
    return name


def normalized_score(env_id: str, ret: float) -> float:
    """D4RL normalised score: 100 * (return - random) / (expert - random)."""
    lo, hi = D4RL_REF_SCORES[family(env_id)]
    return 100.0 * (ret - lo) / (hi - lo)
