"""The one error type of the dataset loaders."""
from __future__ import annotations


class DatasetError(ValueError):
    """Bad dataset input: a missing folder or file, an unreadable or truncated image, a size mismatch,
    an empty association, a non-finite pose. The message names the path and the line or frame."""
