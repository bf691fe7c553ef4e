"""Dataset generation: relations, instructions, episodes, expert trajectories, QA, Parquet I/O."""
