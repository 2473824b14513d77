"""What a recorded stream says about a joint: its noise and its dynamics (layer 4 of core).

:mod:`.noise` identifies the encoder and process noise of a joint from its positions;
:mod:`.dynamics` fits damping and gain from positions and effort. Rule: imports the ground,
``linear``, ``models`` and ``estimators`` only, and takes plain arrays and floats, never a
config.
"""
