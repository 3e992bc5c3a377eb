"""Optical flow core: Horn-Schunck, windows, EOF, derotation. Pure: no I/O, no clocks."""
