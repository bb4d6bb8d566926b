"""wnepo.buffers."""
