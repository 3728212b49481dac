"""imap: interactive exploration for object-level mapping."""
