"""CPRL harness: SAC with cumulative predictive-information regularization, and baselines."""

import os as _os

__version__ = "0.1.0"

# OpenMP threads that wait for work sleep at once instead of spinning (GNU OpenMP's default
# spins for a while first). Without this, two runs that share a machine spin on the cores the
# other needs, and both slow to a crawl (README, "Runs that share a machine"). OpenMP reads
# it when torch loads, so it is set here, before anything of cprl imports torch; an explicit
# OMP_WAIT_POLICY in the environment wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
