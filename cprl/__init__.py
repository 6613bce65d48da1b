"""CPRL harness: SAC with cumulative predictive-information regularization, and baselines."""

__version__ = "0.1.0"
