"""Losses as pure tensor functions: WTA, consistency, teacher targets."""
