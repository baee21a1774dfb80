"""Test-session settings shared by every test folder."""

import os

# Same as the package sets on import, but before any test module imports torch first.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
