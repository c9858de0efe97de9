"""Closed-loop tracking: the robot's measured position fed back into the switching leg method.

``rule`` chooses the closed loop's threshold, planning margin and speed from ε and the tracker;
``replan`` plans the rest of the curve from where the robot is; ``closed_loop`` is the sans-I/O
controller that decides when to re-plan, which queued segments to replace, and when to hold.
"""
