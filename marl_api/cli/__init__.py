"""Hydra entry points (`marl-eval`), their config schemas, checks and builders."""
