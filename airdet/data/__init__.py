"""Data handling: support crops (more in the data and evaluation issue)."""
