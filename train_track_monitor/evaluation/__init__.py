"""Scoring an estimate against the truth (docs/evaluation.md). May import detection, rail, sim, io."""
