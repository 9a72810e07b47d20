"""Drivers that put the core together: recordings, the offline estimate, simulate, tune and report.

May import any core folder; the core never imports it.
"""
