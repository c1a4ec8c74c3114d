"""The VAE tests' helpers live in tests/conftest.py (shared with tests/commands); re-exported for the VAE tests."""
from conftest import sea, write_set  # noqa: F401
