"""Vehicle configuration files, installed as package data ``fahex_analysis.data``."""
