"""Offline estimates from the whole record: the Rauch-Tung-Striebel smoother (layer 4 of core).

:mod:`.rts` runs the forward Kalman pass and the backward pass over a recorded stream.
Rule: imports the ground, ``linear``, ``models`` and ``estimators`` only, and takes plain
arrays and floats, never a config.
"""
