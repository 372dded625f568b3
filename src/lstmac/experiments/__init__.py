"""lstmac.experiments."""
