"""Shared pytest setup: import the repo's packages from a checkout, register the test tiers."""
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def pytest_configure(config):
    config.addinivalue_line("markers", "liggghts: runs the real LIGGGHTS engine on a tiny scene")
    config.addinivalue_line("markers", "slow: long validation run, not in the default test run")
    config.addinivalue_line("markers", "slurm: real batch jobs on a one-node Slurm on localhost")
