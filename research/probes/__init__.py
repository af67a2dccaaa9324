"""Diagnostic probes of the learning investigation (issue 10), kept because the README's
conclusions rest on them; each writes JSON lines into ``research/results/probes/``.

  expert_cloning.py    a hil learner trained on expert-filled replay only: which skills it learns
  margin_probe.py      the margin loss alone on expert records: dead encoders, rates, inits
  live_navigation.py   navigation accuracy of a learner inside the real trainer
  margin_breakdown.py  a trained learner's newest labelled records scored by kind of decision
  eval_trace.py        where greedy evaluation episodes go wrong (imported by ``--trace``)

Run from the repository root, e.g. ``python research/probes/margin_probe.py --help``.
"""
