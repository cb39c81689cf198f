"""Test-session setup: import dgslam before anything loads torch, so its OMP_WAIT_POLICY default (passive
waiting, see dgslam/__init__.py) applies to the whole suite."""
import dgslam  # noqa: F401
