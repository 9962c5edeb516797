"""The browser UI of `studio serve` (viser): panels, plots, keys and buttons; no learning code."""
