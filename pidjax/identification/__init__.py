"""Identification: a plant with a dead time fitted to a measured record (a
step test, several steps, a PRBS, a relay test) by least squares through
the exact open-loop response."""
