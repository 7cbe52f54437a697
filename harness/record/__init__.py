"""What a run is and what it holds: its directory and files, its identity and result hash, the paths
a command writes, plugins, the harness's evaluation, a saved agent, threads, and the paper's
figures as data. Imports nothing of running/, reading/ or the doors."""
