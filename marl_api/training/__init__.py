"""Approximate multiagent policy iteration (the paper's Fig. 7): one file a
phase (`sample`, `value`, `improve`, `distil`, `assess`), the loop that runs them (`loop`), the
state it carries between iterations (`state`) and the generators it derives (`seeding`), its
checkpoints (`checkpoint`), outputs (`outputs`, `animation`), export (`export`) and the loading of
a trained run's controllers for `marl-eval` (`load`)."""
