import os

import torch
from hypothesis import settings

torch.set_num_threads(int(os.environ.get("MARL_TEST_THREADS", "1")))
settings.register_profile("ci", deadline=None, print_blob=True)
settings.load_profile("ci")
