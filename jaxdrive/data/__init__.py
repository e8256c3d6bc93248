"""Data formats and readers."""
