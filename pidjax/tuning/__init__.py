"""The tuning drivers: the settings objects, tune, pareto and the Retuner,
their progress and their results."""
