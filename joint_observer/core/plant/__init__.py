"""What a loop is built from besides the observer (layer 4 of core).

The simulated joint, its encoder's faults and the control law.

:mod:`.simulation` steps the joints and quantizes their encoder, :mod:`.faults` parses and
injects the encoder faults, :mod:`.control` is the state feedback and the reference. Rule:
imports the ground, ``linear``, ``models`` and ``estimators`` only, and takes plain values,
never a config.
"""
