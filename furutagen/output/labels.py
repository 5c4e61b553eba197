"""The states' symbols, units and words, for figures and files (no matplotlib here: a command
describes its figures before, or without, importing it; see `furutagen.output.figure_pool`)."""

#: Symbol, unit and words of each state. The run figures (`state`, `closed_loop`, `motor_input`,
#: `torque`, `poses`) write their symbols in Unicode (θ₁, π, τ, uₘₐₓ) rather than mathtext:
#: mathtext's parser costs about 0.2 s to build in each process and milliseconds per label per
#: figure (its cache is per renderer), a fifth of what `simulate`'s figures cost.
STATE_LABELS = {
    "theta0": ("θ₀", "rad", "arm angle"),
    "theta1": ("θ₁", "rad", "pendulum angle"),
    "dtheta0": ("dθ₀/dt", "rad/s", "arm angular velocity"),
    "dtheta1": ("dθ₁/dt", "rad/s", "pendulum angular velocity"),
}
STATE_INDEX = {"theta0": 0, "theta1": 1, "dtheta0": 2, "dtheta1": 3}
