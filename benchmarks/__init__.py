"""Throughput benchmarks, each printing one JSON line per measurement (committed under
``results/``, cited in docs/performance.md):

  world_throughput.py      world steps per second (vmapped layouts)
  protocol_throughput.py   micro-steps and feedback requests per second of the protocol
  train_throughput.py      acting, update and end-to-end rates of the trainer
  learning_throughput.py   a real run of the main command's shape, its time split, FLOPs, GFLOP/s
  update_throughput.py     the update alone: lanes x devices x kernels x batch

Learning-curve experiments, probes and committed run folders are research, in ``research/``.
"""
