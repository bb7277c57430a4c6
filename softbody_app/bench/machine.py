"""The machine a bench ran on, and pinning the run to one core so costs compare."""
from __future__ import annotations

import datetime as _dt
import os
import platform


def pin_to_one_core() -> str:
    """Restrict this process to one CPU and one thread per pool; returns what was done.

    threadpoolctl is used when installed; otherwise the BLAS pool keeps its size but,
    with the process pinned to one CPU, all its threads share that single core.
    """
    notes = []
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        notes.append(f"pinned to CPU {cpus[-1]} (sched_setaffinity)")
    except (AttributeError, OSError) as exc:  # not Linux: say so rather than pretend
        notes.append(f"could not pin to one CPU ({exc.__class__.__name__})")
    # for any child process; numba's own pool is left alone: the kernels are serial, and
    # changing NUMBA_NUM_THREADS after its threads started makes the next compile fail
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
        notes.append("thread pools limited to 1 (threadpoolctl)")
    except ImportError:
        notes.append("threadpoolctl not installed: BLAS thread count not limited, "
                     "but its threads share the pinned CPU")
    return "; ".join(notes)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _blas() -> str:
    try:
        from threadpoolctl import threadpool_info

        return "; ".join(f"{p.get('internal_api')} {p.get('version')} ({p.get('num_threads')} threads)"
                         for p in threadpool_info()) or "unknown"
    except ImportError:
        pass
    try:
        import numpy as np

        blas = np.show_config(mode="dicts").get("Build Dependencies", {}).get("blas", {})
        return f"{blas.get('name', '?')} {blas.get('version', '')}".strip()
    except Exception:
        return "unknown"


def load_average() -> str:
    try:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "unknown"


def machine_info() -> dict:
    import numba
    import numpy
    import scipy

    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "date": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "cpu": _cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores_at_start": usable,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
        "blas": _blas(),
        "load_average": load_average(),
    }
