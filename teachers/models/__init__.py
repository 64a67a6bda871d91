"""Forecasting models: backbones and the MISC heads."""
