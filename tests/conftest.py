"""Test-session settings shared by every test module."""

from __future__ import annotations

import os

# The networks in tests are tiny: one thread per process is faster than two, and far faster
# when the machine's two cores are shared. Subprocesses of CLI tests inherit this too.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")
