"""Command-line interface (bin/chutescope)."""
