"""Benchmarks behind the README's tables, each printing one JSON line per measurement:

  world_throughput.py     world steps per second (vmapped layouts)
  protocol_throughput.py  micro-steps and feedback requests per second of the protocol
  train_throughput.py     acting, update and end-to-end rates of the trainer
  learning_curve.py       success on unseen layouts vs requests, with the live measures
  navigation_probe.py     the network alone on expert-labelled moves (held-out accuracy)

``probes/`` holds one-off diagnostics of the learning investigation; their results are in
``results/probes/`` and their conclusions in the README.  Results: ``results/`` (see its README).
"""
