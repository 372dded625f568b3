"""lstmac.references."""
