import os
import random
import sys

import pytest
import torch

sys.path.insert(0, os.path.dirname(__file__))  # tests/reference.py


def pytest_report_header(config):
    return f"torch {torch.__version__}, {torch.get_num_threads()} threads"


@pytest.fixture
def fresh_seed(request):
    """A new random seed each run; printed on failure so the case can be replayed."""
    seed = int(os.environ.get("TORCH_HDAO_TEST_SEED", random.SystemRandom().randrange(2**31)))
    request.node.user_properties.append(("seed", seed))
    print(f"fresh_seed={seed} (replay with TORCH_HDAO_TEST_SEED={seed})")
    return seed


def pytest_collection_modifyitems(config, items):
    if torch.cuda.is_available():
        return
    skip_gpu = pytest.mark.skip(reason="needs CUDA: run through the device tool")
    for item in items:
        if "gpu" in item.keywords:
            item.add_marker(skip_gpu)
