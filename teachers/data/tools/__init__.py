"""Tools over shard sets: bring-your-own predictions, target export, set summaries."""
