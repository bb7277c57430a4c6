"""``sweep.toml``: the exact command, the base scene and the grid, so ``--resume DIR`` can finish a sweep."""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import re
from pathlib import Path

try:  # Python 3.11+
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from ..core.errors import SceneError
from ..core.scene import scene_from_dict, scene_to_dict
from ..fileio import write_text_atomic
from .columns import METRICS
from .executors import EXECUTOR_NAMES
from .grid import Parameter, parse_vary
from .table import writing

MANIFEST = "sweep.toml"
#: a sweep.toml of the largest grid is well under this; a bigger file is not one
MAX_MANIFEST_BYTES = 16 * 2 ** 20
SCHEDULER_PROTOCOLS = ("tcp", "tls", "ws", "wss")
_ADDRESS = re.compile(r"(?:(?:tcp|tls|ws|wss)://)?(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+)(?::(?P<port>\d{1,5}))?")


def _value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else repr(value)
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to TOML")


def _table(lines, name, data, header=None):
    """``data`` as TOML under ``[name]`` (``header``: ``[[name]]`` for an element of an array)."""
    simple = {k: v for k, v in data.items() if not isinstance(v, dict) and not _is_tables(v)}
    lines.append(f"\n{header or f'[{name}]'}")
    lines.extend(f"{k} = {_value(v)}" for k, v in simple.items())
    for k, v in data.items():
        if isinstance(v, dict):
            _table(lines, f"{name}.{k}", v)
        elif _is_tables(v):  # a sub-table after [[x]] belongs to that element of x
            for item in v:
                _table(lines, f"{name}.{k}", item, header=f"[[{name}.{k}]]")


def _is_tables(value) -> bool:
    return isinstance(value, list) and bool(value) and all(isinstance(v, dict) for v in value)


def fingerprint(scene, parameters) -> str:
    """A short hash of the base scene and the grid: every journal line carries it, so that a
    resume can tell this sweep's records from another's."""
    grid = [[p.name, list(p.keys), [list(v) if isinstance(v, tuple) else v for v in p.values]]
            for p in parameters]
    text = json.dumps([scene_to_dict(scene), grid], sort_keys=True, default=list)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:16]


def write_manifest(out_dir, *, command, argv, scene, parameters, options) -> str:
    """Write sweep.toml (whole or not at all); returns the sweep's fingerprint."""
    mark = fingerprint(scene, parameters)
    sweep = {"command": command, "argv": list(argv),
             "created": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC"),
             "points": 1, "fingerprint": mark, **options}
    for p in parameters:
        sweep["points"] *= len(p.values)
    sweep["vary"] = [{"name": p.name, "keys": list(p.keys), "spec": p.spec,
                      "values": [list(v) if isinstance(v, tuple) else v for v in p.values]}
                     for p in parameters]
    lines = ["# softbody sweep: the command, its grid and its base scene (softbody sweep --resume DIR)"]
    _table(lines, "sweep", sweep)
    _table(lines, "scene", scene_to_dict(scene))
    path = Path(out_dir) / MANIFEST
    with writing(path):
        write_text_atomic(path, "\n".join(lines) + "\n")
    return mark


#: what [sweep] may hold, and what each option allows
_SWEEP_KEYS = ("command", "argv", "created", "points", "fingerprint", "vary",
               "executor", "workers", "scheduler", "metric")
_VARY_KEYS = ("name", "keys", "spec", "values")


def _option_problem(key, value):
    if key == "executor" and value not in EXECUTOR_NAMES:
        return f"must be one of {', '.join(EXECUTOR_NAMES)} (got {value!r})"
    if key == "metric" and value not in METRICS:
        return f"must be one of {', '.join(METRICS)} (got {value!r})"
    if key == "workers" and (isinstance(value, bool) or not isinstance(value, int) or value < 1):
        return f"must be an integer >= 1 (got {value!r})"
    if key == "scheduler":
        return scheduler_problem(value) if isinstance(value, str) else f"must be an address (got {value!r})"
    if key in ("command", "created", "fingerprint") and not isinstance(value, str):
        return f"must be a string (got {value!r})"
    if key == "argv" and not (isinstance(value, list) and all(isinstance(a, str) for a in value)):
        return f"must be a list of strings (got {value!r})"
    if key == "points" and (isinstance(value, bool) or not isinstance(value, int)):
        return f"must be an integer (got {value!r})"
    return None


def _parameter(path, i, item) -> Parameter:
    where = f"--resume: {path}: sweep.vary[{i}]"
    if not isinstance(item, dict):
        raise SceneError(f"{where}: must be a table with {', '.join(_VARY_KEYS)} (got {item!r})")
    for key in item:
        if key not in _VARY_KEYS:
            raise SceneError(f"{where}.{key}: unknown key (allowed: {', '.join(_VARY_KEYS)})")
    for key in _VARY_KEYS:
        if key not in item:
            raise SceneError(f"{where}.{key}: missing (not written by softbody sweep)")
    if not isinstance(item["name"], str) or not isinstance(item["spec"], str):
        raise SceneError(f"{where}: name and spec must be strings (got {item['name']!r}, {item['spec']!r})")
    try:  # the values must be what the spec gives, and the keys what the name sets
        parsed = parse_vary(f"{item['name']}={item['spec']}")
    except SceneError as exc:
        raise SceneError(f"{where}: {exc}") from None
    values = item["values"]
    if not isinstance(values, list):
        raise SceneError(f"{where}.values: must be a list (got {values!r})")
    stored = tuple(tuple(x) if isinstance(x, list) else x for x in values)
    if stored != parsed.values or any(type(a) is not type(b) for a, b in zip(stored, parsed.values)):
        raise SceneError(f"{where}.values: must be the values of its spec {item['spec']!r}")
    if item["keys"] != list(parsed.keys):
        raise SceneError(f"{where}.keys: must be {list(parsed.keys)} for {item['name']!r} (got {item['keys']!r})")
    return parsed


def read_manifest(out_dir) -> dict:
    """``{"scene", "parameters", "options", "command", "argv", "fingerprint"}``; ``SceneError``
    (one line naming the key) if it is not a sweep's or was changed into something else."""
    path = Path(out_dir) / MANIFEST
    try:
        if not path.is_file():
            raise FileNotFoundError(path)
        with open(path, "rb") as f:
            raw = f.read(MAX_MANIFEST_BYTES + 1)
    except OSError:
        raise SceneError(f"--resume: {str(out_dir)!r} holds no {MANIFEST} (not a sweep folder)") from None
    if len(raw) > MAX_MANIFEST_BYTES:
        raise SceneError(f"--resume: {path} is larger than {MAX_MANIFEST_BYTES // 2 ** 20} MiB "
                         f"(not written by softbody sweep)")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise SceneError(f"--resume: {path} is not UTF-8 text (not written by softbody sweep)") from None
    except (tomllib.TOMLDecodeError, RecursionError) as exc:
        raise SceneError(f"--resume: {path} is not valid TOML ({' '.join(str(exc).split())})") from None
    for key in data:
        if key not in ("sweep", "scene"):
            raise SceneError(f"--resume: {path}: {key}: unknown table (allowed: sweep, scene)")
    sweep, scene_data = data.get("sweep"), data.get("scene")
    if not isinstance(sweep, dict) or not isinstance(scene_data, dict):
        raise SceneError(f"--resume: {path} is missing its [sweep] or [scene] table (not written by "
                         f"softbody sweep)")
    for key, value in sweep.items():
        if key not in _SWEEP_KEYS:
            raise SceneError(f"--resume: {path}: sweep.{key}: unknown key (allowed: {', '.join(_SWEEP_KEYS)})")
        problem = _option_problem(key, value)
        if problem:
            raise SceneError(f"--resume: {path}: sweep.{key}: {problem}")
    if "vary" not in sweep:
        raise SceneError(f"--resume: {path}: sweep.vary: missing (not written by softbody sweep)")
    if "fingerprint" not in sweep:  # its journal cannot prove which grid its records are of
        raise SceneError(f"--resume: {path}: sweep.fingerprint: missing (written before sweeps had "
                         f"one, or by hand); start a new sweep with --out")
    if not isinstance(sweep["vary"], list) or not sweep["vary"]:
        raise SceneError(f"--resume: {path}: sweep.vary: must be a list of tables (got {sweep['vary']!r})")
    try:
        scene = scene_from_dict(scene_data)
    except SceneError as exc:
        raise SceneError(f"--resume: {path}: scene: {exc}") from None
    parameters = [_parameter(path, i, item) for i, item in enumerate(sweep["vary"])]
    if fingerprint(scene, parameters) != sweep["fingerprint"]:  # its records are of another scene
        raise SceneError(f"--resume: {path}: sweep.fingerprint: the scene or grid was changed after "
                         f"the sweep started (start a new sweep with --out for another scene)")
    options = {k: v for k, v in sweep.items() if k in ("executor", "workers", "scheduler", "metric")}
    return {"scene": scene, "parameters": parameters, "options": options,
            "command": sweep.get("command", ""), "argv": sweep.get("argv", []),
            "fingerprint": sweep["fingerprint"]}


def scheduler_problem(address: str):
    """What is wrong with a Dask scheduler address, or None: ``tcp://HOST:PORT`` (or tls://,
    ws://, wss://, or a bare HOST:PORT)."""
    m = _ADDRESS.fullmatch(address)
    if not m:
        return (f"must be a Dask scheduler address such as tcp://HOST:8786 (protocols: "
                f"{', '.join(SCHEDULER_PROTOCOLS)}; got {address!r})")
    port = int(m.group("port") or 8786)
    if not 0 < port < 65536:
        return f"the port must be in 1..65535 (got {port} in {address!r})"
    return None
