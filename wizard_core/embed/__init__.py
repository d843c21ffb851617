"""Task evidence -> embeddings with the frozen VLA's own prefix encoder (paper §3.1, App. B)."""
