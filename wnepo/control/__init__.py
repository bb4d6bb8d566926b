"""wnepo.control."""
