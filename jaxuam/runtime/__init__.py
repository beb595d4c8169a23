"""What the commands run on: the CLI's shared parts, run files, processes, devices, cost."""
