"""ceil_jax: CEIL (Communication-Efficient Interactive Learning) in pure JAX."""
from . import rules, tasks, world, oracle  # noqa: F401

__version__ = "0.1.0"
