"""arcal package."""
