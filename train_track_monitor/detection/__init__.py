"""From an estimated profile to isolated defects and a track-quality index; the zero-phase band filters they share.

May import io.
"""
