"""Control: waypoint follower, velocity smoother (ruckig) and safety supervisor.

This room imports only core modules and ruckig; drivers use it through small protocols.
"""
