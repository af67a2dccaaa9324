"""Research beside the product: the experiments, probes and committed outputs behind
docs/results.md.  Not a package to import: every script imports only the installed ``ceil_jax``
and runs from the repository root; ``research/README.md`` is the index of them and of what
each produced."""
