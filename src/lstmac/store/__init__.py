"""lstmac.store."""
