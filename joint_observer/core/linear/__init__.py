"""The linear time-invariant system and the gains designed on it (layer 1 of core).

:mod:`.system` holds the continuous model (A, B, C), its discretization at a dt and the
observability/controllability tests; :mod:`.design` places poles and solves the steady-state
Kalman gain. Rule: imports only the ground (``core/*.py``); knows no joint model, estimator
or config.
"""
