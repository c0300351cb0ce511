"""Drivers that run both sides in one place: the in-process closed loop (RobotLoop over an in-process link to the
planner), the socket loopback (two processes over ZeroMQ), the scenarios and reference trajectories.

robot_side never imports solver_side; everything that needs both lives here.
"""
