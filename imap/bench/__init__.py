"""Benchmarks (``python -m imap.bench.<name>``)."""
