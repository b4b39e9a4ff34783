"""The graspmap application: CLI, acquisition -> mapping pipeline, Rerun streaming."""
