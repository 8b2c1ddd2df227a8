"""The error every reader and writer of the dataset format raises for a dataset it cannot use."""
from __future__ import annotations


class DatasetError(ValueError):
    """A dataset directory is missing, corrupt or does not match what the command expects."""
