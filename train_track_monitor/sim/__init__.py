"""The truth: full-model response to rails at a speed profile, and the scenario presets. May import model, rail, io."""
