"""How big and how long each bench section runs: ``full``, ``quick`` and ``tiny`` (tests)."""
from __future__ import annotations

from dataclasses import dataclass, field, replace

SECTIONS = ("work-precision", "contact", "stability", "scaling")
OUR_INTEGRATORS = ("explicit-euler", "midpoint", "rk4", "implicit-euler")
ADAPTIVE_INTEGRATORS = ("dopri5", "dop853")  #: run where the core has them
SCIPY_METHODS = ("RK45", "DOP853", "Radau", "BDF", "LSODA")
#: every decade from 1e-2 to 1e-9: the adaptive methods' rtol sweep
ADAPTIVE_TOLERANCES = tuple(10.0 ** -k for k in range(2, 10))


@dataclass(frozen=True)
class BenchConfig:
    name: str
    # work-precision, smooth case (the free preset)
    wp_n: int = 10                      #: particles per edge
    wp_duration: float = 1.0            #: simulated time, s
    wp_halvings: int = 7                #: dt sweep: this many halvings below the start
    wp_implicit_start_dt: float = 0.02  #: implicit Euler has no limit: start here, s
    #: solve_ivp rtol: down to where RK45, DOP853 and LSODA reach 1e-8 error
    wp_tolerances: tuple = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
    wp_adaptive_tolerances: tuple = ADAPTIVE_TOLERANCES  #: our adaptive methods' rtol
    max_steps: int = 200_000            #: no run of ours takes more steps than this
    run_budget: float = 45.0            #: CPU s; a solve_ivp run over it is abandoned
    repeats: int = 5                    #: most timing repeats (minimum taken) until 1 s of CPU in all
    # contact work-precision: the tilted drop (impact, bounce, sliding), bench/contact_precision.py
    contact_n: int = 10
    contact_duration: float = 1.0
    contact_reference_dt: float = 1 / 32000  #: s, RK4's reference (checked by midpoint at twice it)
    #: each sweep's largest dt (s), halved ``contact_halvings`` times
    contact_start_dt: tuple = (("explicit-euler", 1e-3), ("midpoint", 2e-3), ("rk4", 2e-3),
                               ("implicit-euler", 8e-3))
    contact_halvings: int = 4
    contact_adaptive_tolerances: tuple = (1e-2, 1e-3, 1e-4, 1e-5, 1e-6)  #: rtol on the drop
    # stability
    stab_presets: tuple = ("plane", "tilted-plane", "sphere", "bowl", "free")
    stab_n: int = 10
    stab_duration: float = 2.0
    stab_max_steps: int = 60_000        #: bisection stops below dt = duration / this
    stab_precision: float = 0.05        #: bisection stops at hi/lo <= 1 + this
    hard_n: int = 5
    hard_stiffness: tuple = (2e3, 2e4, 2e5)
    hard_damping: tuple = (0.0, 60.0, 200.0)
    implicit_ladder: tuple = (0.001, 0.004, 0.016, 0.05)  #: implicit Euler dts tried, s
    damping_n: int = 10
    damping_duration: float = 2.0
    damping_dts: tuple = (0.001, 0.004, 0.016, 0.05)
    energy_tolerance: float = 0.01      #: relative energy gain allowed
    # scaling
    scaling_n: tuple = (5, 8, 10, 15, 20, 30)
    scaling_seconds: float = 1.0        #: wall time per (n, integrator) timing
    scaling_bodies_n: int = 10          #: particles per edge of each cube of the two-cube row
    integrators: tuple = OUR_INTEGRATORS
    adaptive_integrators: tuple = ADAPTIVE_INTEGRATORS
    scipy_methods: tuple = SCIPY_METHODS
    sections: tuple = field(default=SECTIONS)

    def only(self, sections) -> "BenchConfig":
        return replace(self, sections=tuple(s for s in SECTIONS if s in sections))


FULL = BenchConfig("full")

QUICK = BenchConfig(
    "quick", wp_n=6, wp_halvings=4, wp_tolerances=(1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10),
    max_steps=60_000,
    run_budget=10.0, repeats=1, contact_n=6,
    stab_presets=("plane", "bowl", "free"), stab_n=5, stab_max_steps=20_000, stab_precision=0.1,
    hard_n=4, implicit_ladder=(0.002, 0.016, 0.05), damping_n=5, damping_duration=1.0,
    damping_dts=(0.002, 0.008, 0.032), scaling_n=(5, 8, 10, 15), scaling_seconds=0.3)

#: for the tests: a 3x3x3 body and short runs (well under a minute in all)
TINY = BenchConfig(
    "tiny", wp_n=3, wp_duration=0.5, wp_halvings=4, wp_tolerances=(1e-4, 1e-7),
    wp_adaptive_tolerances=(1e-3, 1e-5, 1e-7), contact_adaptive_tolerances=(1e-3, 1e-4),
    max_steps=20_000, run_budget=5.0, repeats=1, contact_n=3, contact_reference_dt=1 / 8000,
    contact_start_dt=(("explicit-euler", 1e-3), ("midpoint", 2e-3), ("rk4", 2e-3),
                      ("implicit-euler", 4e-3)), contact_halvings=2,
    stab_presets=("plane",), stab_n=3, stab_duration=1.0, stab_max_steps=10_000,
    stab_precision=0.1, hard_n=3, hard_stiffness=(2e3, 2e5), hard_damping=(0.0, 60.0),
    implicit_ladder=(0.004, 0.05), damping_n=3, damping_duration=0.5, damping_dts=(0.004, 0.05),
    scaling_n=(3, 4), scaling_seconds=0.05, scaling_bodies_n=3, scipy_methods=("DOP853", "Radau"))

CONFIGS = {"full": FULL, "quick": QUICK, "tiny": TINY}
