"""Tools over shard sets: bring-your-own predictions, target and submission export, summaries."""
