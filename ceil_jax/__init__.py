"""ceil_jax: CEIL (Communication-Efficient Interactive Learning) in pure JAX.

Top-level API: ``Config``, ``Values``, ``train(config, key)``, ``sweep(config, costs, seeds)``,
``make_train(config)``; the modules hold the pieces (see README)."""
from . import devices  # first: CEIL_JAX_HOST_DEVICES CPU devices, before JAX's backend starts (devices.py)

devices.configure_host_devices()
devices.configure_processes()  # CEIL_JAX_COORDINATOR etc.: jax.distributed over several processes

from . import rules, tasks, world, oracle, config, protocol, scripted  # noqa: F401,E402
from .config import Config, Values  # noqa: F401,E402
from . import network, replay, losses, learner, training, driver  # noqa: F401,E402
from .training import make_train  # noqa: F401,E402
from .driver import sweep, train  # noqa: F401,E402

__version__ = "0.1.0"
