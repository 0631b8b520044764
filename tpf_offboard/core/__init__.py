"""Layer 0: the state layout, vehicle parameters, the safe expression parser, rotations and the
casadi-to-C compiler. Imports nothing else of the project."""
