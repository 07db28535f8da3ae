"""``python -m gammawatch.ground_station dashboard --config FILE``: the operator's web dashboard."""
