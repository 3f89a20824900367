"""Questions asked of many runs: compare, bench, speed, campaign, family, tune, one run's report,
and the sweep that runs them (its executor, record file and clusters)."""
