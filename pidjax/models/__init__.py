"""The models: plants, the controller's structure, the delay models. Nothing
here imports another layer."""
