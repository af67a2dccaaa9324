"""Research beside the product: the experiments and diagnostics behind docs/results.md and
docs/reproduction.md, and their outputs.  Everything here imports the installed ``ceil_jax``;
run the scripts from the repository root (``python research/learning_curve.py --help``).

  learning_curve.py    success on unseen layouts vs requests for variants (``--set``, ``--sweep``)
  navigation_probe.py  the network alone on expert-labelled moves (held-out accuracy)
  probes/              one-off diagnostics of the learning investigation
  results/             their outputs (JSON lines, CSV, figures; logs gzipped)
  runs/                committed run folders of experiments/run.py (config, metrics, summary,
                       figures; checkpoints are not committed)
"""
