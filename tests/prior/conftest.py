"""One torch thread per test process: the machine's 2 cores are shared (and pytest-xdist runs 2 workers);
oversubscribed OpenMP threads make small torch ops many times slower."""
import pytest


@pytest.fixture(autouse=True, scope="session")
def _torch_one_thread():
    import torch
    torch.set_num_threads(1)
