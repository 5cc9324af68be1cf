"""washlab command line and stage orchestration."""
