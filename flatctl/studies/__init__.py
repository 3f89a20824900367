"""Questions asked of many runs: compare, bench, speed, campaign, family, tune, sweep, one run's
report."""
