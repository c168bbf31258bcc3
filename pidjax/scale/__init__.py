"""Tuning at scale: sweep in chunks over devices and processes, checkpoints to
resume it."""
