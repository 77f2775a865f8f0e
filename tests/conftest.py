import pytest
import torch


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # Tiny networks run fastest on one thread, and a busy second core cannot slow us down.
    torch.set_num_threads(1)
