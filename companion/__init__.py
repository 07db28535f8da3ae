"""The per-drone companion process (``python -m companion``)."""
