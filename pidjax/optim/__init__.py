"""The optimisers, independent of the loop: the GA (GAOT's operators) and the
gradient refinement."""
