"""The tiny training configuration shared by the trainer's test modules (test_train.py,
test_driver_schedule.py): equal configurations share one compiled program (tests/conftest.py)."""
from ceil_jax import Config
from ceil_jax import training as TR

TINY = dict(n_worlds=4, chunk=8, batch_size=16, replay_capacity=4096, budget=96, eval_every=48, eval_layouts=4,
            replay_ratio=1.0, learning_starts=16, heldout_states=64)  # 64: as tests/cli_helpers.py's TINY


def trainer(config: Config, lanes: int):
    return TR.make_train(config, lanes)


def tiny(**kw):
    return Config(**(TINY | kw))
