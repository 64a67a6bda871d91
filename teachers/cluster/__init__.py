"""Teacher targets: weighted trajectory k-means over ensemble predictions and its shard format."""
