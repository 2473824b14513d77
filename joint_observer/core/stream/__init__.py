"""From JointState messages to estimates, one by one or a whole record at once (layer 6).

:mod:`.pipeline` is the observer node's core (a message in, an estimate out, with its drops
and resets), :mod:`.filler` the velocity filler's, :mod:`.warm` compiles their kernels ahead
of use. Rule: may import every layer below (``config`` included); nothing in core imports it
but ``stream`` itself.
"""
