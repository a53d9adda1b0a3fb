import os

import pytest

import torch
from hypothesis import settings

torch.set_num_threads(int(os.environ.get("MARL_TEST_THREADS", "1")))
settings.register_profile("ci", deadline=None, print_blob=True)
settings.load_profile("ci")

# The quick tier (`bash scripts/test.sh --quick`: `-m "not slow"`), which exercises every module in
# about a minute: the tests of these files start processes, train several iterations or start Ray,
# and run in the full suite only, except those marked `quick`.
SLOW_FILES = {
    "test_animation.py",
    "test_backends_ray.py",
    "test_bad_commands.py",
    "test_bench.py",
    "test_cli_eval.py",
    "test_export_safety.py",
    "test_extending.py",
    "test_propositions.py",
    "test_pursuit_pettingzoo.py",
    "test_run_folder.py",
    "test_run_safety.py",
    "test_train_config.py",
    "test_train_every_problem.py",
    "test_train_export.py",
    "test_train_resume.py",
    "test_train_run.py",
    "test_user_problem.py",
}


def pytest_collection_modifyitems(items):
    for item in items:
        if item.path.name in SLOW_FILES and item.get_closest_marker("quick") is None:
            item.add_marker(pytest.mark.slow)
