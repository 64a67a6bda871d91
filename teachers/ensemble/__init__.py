"""Ensemble members: training N MISC models and dumping their predictions as shards."""
