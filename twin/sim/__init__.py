"""Simulation: the closed-loop runner, the scanner-loop solve, and the lever + contact passes."""
