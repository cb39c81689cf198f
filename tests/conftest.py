"""Test-session setup: import dgslam before anything loads torch, so its OMP_WAIT_POLICY default (passive
waiting, see dgslam/__init__.py) applies to the whole suite."""
import dgslam  # noqa: F401
import pytest  # noqa: E402
import torch  # noqa: E402


@pytest.fixture
def one_torch_thread():
    """For tiny tests: one torch thread avoids oversubscription on the shared 2-core machine (restored after)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
