"""The model layer: what the pendulum *is*, as symbols, numbers and graphs.

``symbols``       the one place sympy symbols are made, in their fixed orderings
``params``        `Params` (SI), presets with sources, TOML/--set loading and validation
``conventions``   furutagen's and Quanser's sign conventions for states, matrices and files
``derivation``    the paper's step-by-step Euler-Lagrange derivation -> `Dynamics`
``dynamics``      `Dynamics` (M, C, C_seed, G, D, B, T, U) and its identities
``errata``        the paper's slips, found by recomputing them
``urdf``/``chain`` the prototype's URDF and the generic serial-chain derivation from any URDF
``plant``         `Plant`: mechanics + actuator + friction + saturation, resolved once
``casadi_model``  the plant as CasADi SX Functions with named inputs and outputs
``numeric``       numeric evaluation of a plant (CasADi graph) for the Python engines
``modelcache``    the on-disk cache of built graphs, keyed by everything that shapes them
``multibody``     Pinocchio's multibody dynamics on a URDF (the CAD-side reference)
``export``        text/LaTeX/JSON renderings of a derivation

May import: `furutagen.core`. Nothing above.
"""
