"""Command-line entry points of imap."""
