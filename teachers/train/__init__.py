"""The MISC trainer: loop, checkpoints, DDP."""
