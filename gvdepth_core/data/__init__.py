"""Dataset readers (see the training issue for the full set)."""
