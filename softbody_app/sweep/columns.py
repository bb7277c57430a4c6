"""The columns of a sweep's table (a light module: the command line's parser reads it)."""
from __future__ import annotations

#: what a record holds besides the varied values, in table order (SI units)
RECORD_COLUMNS = (
    "status",            #: ok, diverged, or error (the point could not be run)
    "diverged",          #: true if the run stopped with SimulationDiverged
    "diverged_at",       #: s, simulated time of the last finite state
    "suggested_dt",      #: s, the divergence's suggested stable step
    "steps",             #: steps taken
    "sim_seconds",       #: s, simulated time reached
    "max_penetration",   #: m, deepest penetration into a collider over every step
    "energy_start",      #: J, total energy (kinetic + spring + gravity) at t = 0
    "energy_final_rel",  #: (E_end - E_start) / energy scale
    "energy_max_rel",    #: (max over steps of E - E_start) / energy scale
    "kinetic_final",     #: J, kinetic energy at the end
    "newton_iterations",  #: implicit Euler only: totals over the run
    "cg_iterations",
    "wall_seconds",      #: s, building the model and running it (the only column that varies)
    "error",             #: why the point could not be run
)
TIMING_COLUMNS = ("wall_seconds",)

#: the numeric columns a plot can show (``--metric``)
METRICS = ("energy_max_rel", "energy_final_rel", "max_penetration", "kinetic_final", "diverged_at",
           "steps", "sim_seconds", "newton_iterations", "cg_iterations", "wall_seconds")
DEFAULT_METRIC = "energy_max_rel"
