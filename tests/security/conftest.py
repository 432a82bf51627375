"""The security tests share the deploy tests' helpers: certificates and shipped configs."""

import sys
from pathlib import Path

DEPLOY_TESTS = str(Path(__file__).resolve().parents[1] / "deploy")
if DEPLOY_TESTS not in sys.path:
    sys.path.insert(0, DEPLOY_TESTS)

from shipped_zenoh import declared  # noqa: E402, F401  (a fixture, shared with tests/deploy)
