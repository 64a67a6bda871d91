"""Data layer: source adapters, scenario schema, shards and the model-facing view."""
