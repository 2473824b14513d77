"""The closed loop in theory and in numbers (layer 6 of core).

The nominal response and its noise band, the analysis ``joint-observer analyze`` prints, the
lesson's lab.

Rule: may import every layer below (``config`` included); nothing in core imports it but
``closed_loop`` itself.
"""
