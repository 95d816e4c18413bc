"""Figure scripts (one PNG each, `python -m figures.<name>`) and `python -m figures.render`."""
