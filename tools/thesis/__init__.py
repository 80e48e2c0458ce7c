"""The thesis: its claims reproduced over CAN (``reproduce``), chapter 5's estimation examples
and scores, and the accuracy of each sensor kind."""
