"""Guidance core: the paper's hybrid law (eqs 14-32). Pure: no I/O, no clocks."""
