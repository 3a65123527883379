"""Figures and tables of the report stage. Plot functions take data and return a Figure;
the stage saves and closes it."""
