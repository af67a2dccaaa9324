"""ceil_jax: CEIL (Communication-Efficient Interactive Learning) in pure JAX."""
from . import rules, tasks, world, oracle, config, protocol, policies  # noqa: F401
from .config import Config, Values  # noqa: F401

__version__ = "0.1.0"
