"""lstmac.core."""
