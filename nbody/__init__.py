"""n-DOF near time-optimal braking (Sec. IV): decoupling, modal input bounds, MJX simulation.

Not implemented yet: this package is the home of issue 6 and currently exports nothing.
"""
