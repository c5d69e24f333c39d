"""Figures drawn from stored results only (never re-running physics)."""
