"""Full-car designs: the EH force loop, the baselines, the full-car RMPC and QP-MPC, tuning.

These build on the generic engines of :mod:`ehas.design` (Lie/RMPC, fuzzy, fractional
calculus, Lyapunov checks) and on the full-car models of :mod:`ehas.models`.
"""
