"""The analysis layer: linearization and stability, phase space, cross-checks of the model.

``linearization``  equilibria theta1 = k pi, A, B, eigenvalues, classes, controllability
``phase``          the potential, phase portraits in the plane and on the cylinder S1 x R
``crosscheck``     hand derivation vs generic URDF derivation vs Pinocchio at random states

May import: `furutagen.core`, `furutagen.model`, `furutagen.sim`.
"""
