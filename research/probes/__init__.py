"""Diagnostic probes of the learning investigation, kept because the docs' conclusions rest on
them; each appends JSON lines to ``research/results/probes/``.  ``research/README.md`` lists
every probe, what it measures and the result it produced; run them from the repository root,
e.g. ``python research/probes/margin_probe.py --help``."""
