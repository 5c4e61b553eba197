"""The simulation layer: inputs, engines, the sampled closed loop and batches.

``torque``      input SPECs (zero, pulse, step, sine, csv) with their breakpoints
``simulation``  `simulate` on IDAS/CVODES (CasADi), scipy, Pinocchio, or a registered engine
``engines``     the registry of engines that higher layers provide (the generated C registers "c")
``batch``       many runs on one grid
``budget``      a long run's work estimated (a probe of its first second) and refused over budget

May import: `furutagen.core`, `furutagen.model`.
"""
