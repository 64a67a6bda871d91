"""Dataset readers and the traffic generator: each turns its source into scenarios."""
