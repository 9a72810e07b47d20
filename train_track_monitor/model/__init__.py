"""The vehicle as data and its models: M, C, K, contact (Eq. 11.1-11.7), state space, modal reduction,
discretisation.

May import io.
"""
