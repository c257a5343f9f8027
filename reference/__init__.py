"""Ground truth, metrics, comparison and figure scripts."""
