"""The ground-station service (``python -m ground_station``)."""
