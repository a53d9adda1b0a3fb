"""The Hydra config tree, a package so that Hydra finds it in an installed marl_api (pkg://marl_api.configs)."""
