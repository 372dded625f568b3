"""lstmac.bounds."""
