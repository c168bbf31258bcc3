"""The seed paper's study, end to end, and what goes beyond it."""
