"""Small shared helpers (atomic file writing, CLI plumbing)."""
