"""What a loop is measured by: the indices and step measures, the frequency
response and margins, the public evaluation functions (evaluate, simulate,
margins, ...), which plan the kernels' grids, and the constraints."""
