"""The deploy tests' shared fixture (tests/security uses it too)."""

from shipped_zenoh import declared  # noqa: F401  (a fixture)
