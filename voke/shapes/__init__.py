"""Shape representations of the robot.

Piecewise constant curvature (PCC) kinematics and fitting (:mod:`voke.shapes.pcc`) and key points
in the base frame, metres (:mod:`voke.shapes.points`).
"""
