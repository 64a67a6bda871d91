"""The on-disk formats between stages: each type, its Arrow I/O and the shard-set writer."""
