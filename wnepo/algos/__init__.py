"""wnepo.algos."""
