"""The applications: the `swarmcover` CLI and its commands, demo, fault campaigns, bench,
Monte Carlo executors, plots and outputs. Nothing outside this package imports it."""
