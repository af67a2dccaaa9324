"""Diagnostic probes of the learning investigation, kept because the docs' conclusions rest on
them; each writes JSON lines into ``research/results/probes/`` (``docs/results.md`` cites them).

  expert_cloning.py     a hil learner trained on expert-filled replay only: which skills it learns
  margin_probe.py       the margin loss alone on expert records: dead encoders, rates, inits
  live_navigation.py    navigation accuracy of a learner inside the real trainer
  margin_breakdown.py   a trained learner's newest labelled records scored by kind of decision
  eval_trace.py         where greedy evaluation episodes go wrong (imported by ``--trace``)
  greedy_loop.py        where a greedy snapshot repeats a decision that changes nothing
  replay_loops.py       how much of a run's execution replay is such a no-op loop
  noisy_eval.py         the test-time evaluation with a little exploration
  transition_labels.py  what a run's transition ring holds by age (the teacher's labels)
  root_gate.py          the [do] gate on the main task at the episode's start, against the success from there
  main_task_executions.py  when a gated learner executes the main task (from the start or after progress)
  multiprocess_gloo.py  one JAX program over two local CPU processes (issue 21)

Run from the repository root, e.g. ``python research/probes/margin_probe.py --help``.
"""
