"""The config schemas and the checks of their values: the typed nodes of the Hydra config tree
(`configs/`, BenchMARL's one group a concern, each YAML on a dataclass) and the checks that refuse
a bad value before any work, naming its key. The command line and the Python API both compose and
check configs through these, so they live in the library, below the trainer and the commands."""
