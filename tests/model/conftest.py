import pytest
import torch


@pytest.fixture(autouse=True)
def _one_intra_op_thread():
    """On a shared small CPU, a second intra-op thread that is not scheduled stalls every
    parallel region (100x slower steps seen here); these tiny tensors gain nothing from it."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
