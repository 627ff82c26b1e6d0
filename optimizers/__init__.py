"""Trajectory optimizers: a generic DDP/iLQR solver and the MyBot arm written as its problem."""
