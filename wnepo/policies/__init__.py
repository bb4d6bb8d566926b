"""wnepo.policies."""
