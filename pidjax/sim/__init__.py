"""The simulation kernels: the closed loop stepped in time (rational, dead
time, sampled data), their matrix exponentials and their exact integrals."""
